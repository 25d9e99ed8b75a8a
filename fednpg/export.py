"""``fednpg export``: a run's policy as plain torch, to run it without this project.

The flat theta becomes ``nn.Linear`` layers (``PolicySpec.slices`` says where each layer
lies in theta) behind the observation normalisation the agents applied, so ``forward``
gives the policy's mean action from raw observations. ``policy.pt`` is its state_dict (load
it with ``load_exported``), ``policy.ts`` the same module as TorchScript (``torch.jit.load``,
no class needed), ``policy.json`` what both mean: shapes, log_std, normalisation, source.
"""
from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from fednpg_agent_node.policy import PolicySpec
from fednpg_agent_node.rollout import ObsNormalizer, make_env
from fednpg_server_node.checkpoint import CheckpointError

from .config import versions

if TYPE_CHECKING:  # evaluate.load_policy reads exports back with this module's functions
    from .evaluate import TrainedPolicy

FORMAT = "fednpg-policy/1"


class ExportedPolicy(nn.Module):
    """Raw observations -> mean action: clip((obs - obs_mean) / obs_std, +-obs_clip), then the
    MLP; the normalisation is the identity (0, 1, inf) for a run without obs_norm. Actions
    are N(mean, exp(log_std)), clipped to the env's action bounds (policy.json)."""

    def __init__(self, spec: PolicySpec):
        super().__init__()
        layers: list[nn.Module] = []
        for (o, i), act in zip(spec.layer_shapes, spec.activations):
            layers += [nn.Linear(i, o, dtype=torch.float64), act.module()]
        self.net = nn.Sequential(*layers)
        f64 = {"dtype": torch.float64}
        self.register_buffer("log_std", torch.zeros(spec.act_dim, **f64))
        self.register_buffer("obs_mean", torch.zeros(spec.obs_dim, **f64))
        self.register_buffer("obs_std", torch.ones(spec.obs_dim, **f64))
        self.register_buffer("obs_clip", torch.tensor(math.inf, **f64))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.clamp((obs - self.obs_mean) / self.obs_std, -self.obs_clip, self.obs_clip))


def to_module(pol: TrainedPolicy) -> ExportedPolicy:
    """The nn.Module computing ``pol.mean``."""
    spec, theta = pol.spec, pol.theta
    module = ExportedPolicy(spec)
    linears = [m for m in module.net if isinstance(m, nn.Linear)]
    state = {"log_std": pol.log_std}
    if pol.norm is not None:
        state.update(obs_mean=pol.norm.mean, obs_std=pol.norm.std, obs_clip=np.float64(pol.norm.clip))
    with torch.no_grad():
        for lin, (ws, bs), (o, i) in zip(linears, spec.slices(), spec.layer_shapes):
            lin.weight.copy_(torch.from_numpy(theta[ws].reshape(o, i)))
            lin.bias.copy_(torch.from_numpy(theta[bs]))
        for name, value in state.items():
            getattr(module, name).copy_(torch.as_tensor(value))
    return module.eval()


def _theta_of(module: ExportedPolicy, spec: PolicySpec) -> np.ndarray:
    """The flat theta ``to_module`` built ``module`` from, bit for bit (float64 copies both ways)."""
    theta = np.empty(spec.d)
    linears = [m for m in module.net if isinstance(m, nn.Linear)]
    for lin, (ws, bs) in zip(linears, spec.slices(), strict=True):
        theta[ws] = lin.weight.detach().numpy().ravel()
        theta[bs] = lin.bias.detach().numpy()
    theta[-spec.act_dim:] = module.log_std.numpy()
    return theta


def read_export(out: str | Path, env: str, spec: PolicySpec, obs_clip: float | None) -> tuple[
        np.ndarray, ObsNormalizer | None]:
    """(theta, normaliser) of the export in ``out``, which must be ``env``'s ``spec`` policy with
    the run's clip ``obs_clip`` (None: a run without obs_norm). Checked as a checkpoint is, since
    a clone of results/ has nothing else to evaluate: exactly the module's float64 tensors, finite,
    std and clip positive, policy.json agreeing with policy.pt; else a one-line CheckpointError.
    The module is built from ``spec``, never from policy.json's shapes."""
    out = Path(out)
    doc = _description(out, env, spec)
    module = _module(out, spec)
    norm = _normaliser(out, doc.get("obs_norm", "missing"), module, obs_clip)
    if doc.get("log_std") != module.log_std.tolist():
        raise _unusable(out, "policy.json and policy.pt disagree on log_std")
    return _theta_of(module, spec), norm


def _unusable(out: Path, why: str) -> CheckpointError:
    return CheckpointError(f"{out} is not a usable export: {why}")


def _description(out: Path, env: str, spec: PolicySpec) -> dict[str, Any]:
    """policy.json, if it describes ``env``'s ``spec`` policy."""
    try:
        doc = json.loads((out / "policy.json").read_text())
    except (OSError, ValueError) as err:
        raise _unusable(out, f"policy.json cannot be read ({type(err).__name__})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise _unusable(out, f"policy.json is not a {FORMAT} description")
    keys = ("env", "obs_dim", "act_dim", "hidden", "activation", "output")
    made = tuple(tuple(v) if isinstance(v := doc.get(k), list) else v for k in keys)
    if made != (env, spec.obs_dim, spec.act_dim, tuple(spec.hidden), spec.activation, spec.output):
        shapes = ", ".join(f"{k} {v}" for k, v in zip(keys[1:], made[1:]))
        raise CheckpointError(f"{out} holds a {doc.get('env')} policy ({shapes}) that does not fit the run's "
                              f"config.yaml ({env}, hidden {list(spec.hidden)})")
    return doc


def _module(out: Path, spec: PolicySpec) -> ExportedPolicy:
    """``spec``'s module with policy.pt's tensors, if they are exactly its float64 ones, finite."""
    module = ExportedPolicy(spec)
    want = module.state_dict()
    try:
        state = torch.load(out / "policy.pt", weights_only=True)
    except Exception as err:  # noqa: BLE001 -- a damaged zip or pickle raises any of a dozen types
        raise _unusable(out, f"policy.pt cannot be read as a state_dict ({type(err).__name__})") from None
    if not isinstance(state, dict) or set(state) != set(want):
        raise _unusable(out, f"policy.pt does not hold the tensors {sorted(want)}")
    for name, ref in want.items():
        t = state[name]
        if not isinstance(t, torch.Tensor) or t.dtype != torch.float64 or t.shape != ref.shape:
            raise _unusable(out, f"policy.pt's {name} is not a float64 tensor of shape {tuple(ref.shape)}")
        if name != "obs_clip" and not bool(torch.isfinite(t).all()):  # no clip is an infinite one
            raise _unusable(out, f"policy.pt's {name} has NaN or infinite entries")
    module.load_state_dict(state)
    return module


def _normaliser(out: Path, described: Any, module: ExportedPolicy, obs_clip: float | None) -> ObsNormalizer | None:
    """The module's normaliser, if policy.json describes the same one and the run's config allows it."""
    if described is None:  # none: a run without obs_norm, or a round before the first merge
        if module.obs_mean.any() or not bool((module.obs_std == 1).all()) or not math.isinf(module.obs_clip):
            raise _unusable(out, "policy.json has no obs_norm, but policy.pt normalises its observations")
        return None
    if not isinstance(described, dict) or sorted(described) != ["clip", "mean", "std"]:
        raise _unusable(out, "policy.json's obs_norm is neither null nor {mean, std, clip}")
    norm = ObsNormalizer(module.obs_mean.numpy(), module.obs_std.numpy(), float(module.obs_clip))
    if obs_clip is None:
        raise CheckpointError(f"{out} normalises its observations, but the run's config.yaml has obs_norm=false")
    if norm.clip != obs_clip:
        raise _unusable(out, f"its normaliser clips at {norm.clip:g}, the run's config.yaml at {obs_clip:g}")
    if not (norm.std > 0).all():
        raise _unusable(out, "its normaliser has a std that is not positive")
    if (described["mean"], described["std"], described["clip"]) != (norm.mean.tolist(), norm.std.tolist(), norm.clip):
        raise _unusable(out, "policy.json and policy.pt disagree on the normaliser")
    return norm


def describe(pol: TrainedPolicy) -> dict[str, Any]:
    """policy.json: everything needed to rebuild and use the module, and where it came from."""
    spec, norm = pol.spec, pol.norm
    env, _ = make_env(pol.cfg.env, 0)
    low, high = env.action_space.low, env.action_space.high
    env.close()
    return {"format": FORMAT, "env": pol.cfg.env, "obs_dim": spec.obs_dim, "act_dim": spec.act_dim,
            "hidden": list(spec.hidden), "activation": spec.activation, "output": spec.output, "dtype": "float64",
            "forward": "raw obs -> mean action: clip((obs - mean) / std, -clip, clip), then the MLP",
            "log_std": pol.log_std.tolist(), "action_low": low.tolist(), "action_high": high.tolist(),
            "obs_norm": None if norm is None else {"mean": norm.mean.tolist(), "std": norm.std.tolist(),
                                                   "clip": norm.clip},
            "round": pol.round, "run": str(pol.run), "checkpoint": str(pol.checkpoint), "algo": pol.cfg.algo,
            "seed": pol.cfg.seed, "versions": versions(),
            "files": {"state_dict": "policy.pt", "torchscript": "policy.ts"}}


def export(pol: TrainedPolicy, out: str | Path) -> list[Path]:
    """Write policy.pt, policy.ts and policy.json into ``out``; the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    module = to_module(pol)
    paths = [out / "policy.pt", out / "policy.ts", out / "policy.json"]
    torch.save(module.state_dict(), paths[0])
    with warnings.catch_warnings():  # torch 2.13 deprecates TorchScript; it is still what libtorch loads
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(module).save(str(paths[1]))
    paths[2].write_text(json.dumps(describe(pol), indent=1) + "\n")
    return paths


def load_exported(out: str | Path) -> ExportedPolicy:
    """The module of an export directory, from policy.json and policy.pt."""
    out = Path(out)
    spec = json.loads((out / "policy.json").read_text())
    module = ExportedPolicy(PolicySpec(spec["obs_dim"], spec["act_dim"], tuple(spec["hidden"]), spec["activation"],
                                       spec["output"]))
    module.load_state_dict(torch.load(out / "policy.pt", weights_only=True))
    return module.eval()
