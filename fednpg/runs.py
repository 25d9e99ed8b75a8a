"""config.yaml of a run directory (DESIGN.md section 5); metrics and checkpoints are the
server's (fednpg_server_node.run_log), shared by the simulator and the ROS server node."""
from __future__ import annotations

from pathlib import Path

import yaml

from fednpg_server_node.run_log import complete_rows
from msgs_adapter.checks import ConfigError
from msgs_adapter.mcap_io import log_home
from msgs_adapter.signing import Verifier

from .config import RunConfig, from_saved, versions


def write_config(out: Path, cfg: RunConfig, extra: dict | None = None) -> None:
    """Create the run directory with its config.yaml; refuse to overwrite an earlier run."""
    if (out / "metrics.csv").exists():
        raise ConfigError(f"{out} already holds a run (metrics.csv): choose another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    doc = {"settings": cfg.to_dict(), "versions": versions(), **(extra or {})}
    (out / "config.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


def rewrite_settings(out: Path, cfg: RunConfig) -> None:
    """Replace a run's settings (a resumed run extended to more rounds), keeping the rest."""
    path = out / "config.yaml"
    doc = yaml.safe_load(path.read_text())
    doc["settings"] = cfg.to_dict()
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
    tmp.replace(path)


def read_config(run: str | Path) -> RunConfig:
    doc = yaml.safe_load((Path(run) / "config.yaml").read_text())
    return from_saved(doc["settings"])


def rounds_done(run: str | Path) -> int:
    """The last round of metrics.csv's complete rows, 0 without any."""
    rows = complete_rows(Path(run) / "metrics.csv")[1]
    return int(rows[-1]["round"]) if rows else 0


def load_verifier(log: str | Path, keys: str | None) -> Verifier | None:
    """The fleet's public keys: ``keys``, or the run directory's ``keys/``."""
    path = Path(keys) if keys else log_home(log) / "keys"
    if not keys and not path.is_dir():
        return None
    return Verifier.load(path)
