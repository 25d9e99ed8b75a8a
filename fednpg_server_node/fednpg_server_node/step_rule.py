"""How a direction y becomes the step on theta: Algorithm 1's rule, or TRPO's line search.

``paper``: theta + eta sqrt(2 N delta / (sum g)^T y) y, Algorithm 1, line 13. Its step
length is right only when y solves sum H_i y = sum g_i; one-step ADMM's y does not, and
under agent selection the curvature y meets was measured at 5x the estimate.

``linesearch`` (the default; the paper's Setup: "the practical settings in TRPO with line
search"): the server asks every participant for the real curvature of y on its batch,
c_i = y^T (H_i + damping I) y, takes s_max = eta sqrt(2 delta / mean c_i), then asks for
the surrogate gain and mean KL at s_max x backtrack^j, j < ls_steps, and keeps the largest
step with KL <= ls_kl_factor x delta and a positive gain: TRPO's step length and
sb3-contrib's 0.8 x 10 schedule, with OpenAI baselines' acceptance (sb3-contrib accepts
KL < delta). The uplink stays O(d): 1 + 2 x ls_steps scalars per agent. An agent that
does not answer by the deadline is left out of the means; with fewer answers than the
quorum (``min_agents``), theta stays, so one batch alone never decides a federated step.
"""
from __future__ import annotations

import math

import numpy as np

from msgs_adapter.envelope import Envelope, make

from .aggregation import Step, trust_region_step
from .config import ServerConfig
from .strategies import Ask, Direction, Outcome


class PaperStep:
    def __init__(self, cfg: ServerConfig):
        self.cfg = cfg

    def begin(self, theta: np.ndarray, d: Direction, agents: list[int], rnd: int) -> Outcome:
        return trust_region_step(theta, d.y, d.g_sum, d.n, self.cfg.delta, self.cfg.eta)

    def next(self, received: dict[int, Envelope]) -> Outcome:
        raise RuntimeError("Algorithm 1's step has no phases")


class LineSearch:
    def __init__(self, cfg: ServerConfig):
        self.cfg = cfg

    def begin(self, theta: np.ndarray, d: Direction, agents: list[int], rnd: int) -> Outcome:
        self.theta, self.y, self.round, self.asked = theta, d.y, rnd, agents
        self.steps: np.ndarray | None = None
        return Ask(make("probe", self.cfg.algo, rnd, d.y, agents=_ids(agents)), "curv", agents, 1)

    def next(self, received: dict[int, Envelope]) -> Outcome:
        ids = sorted(received)
        if len(ids) < min(self.cfg.min_agents, len(self.asked)) or not ids:
            stage = "curvature" if self.steps is None else "trial"
            return self._stay(f"line search: {len(ids)} {stage} repl{'y' if len(ids) == 1 else 'ies'} by the "
                              f"deadline, of {len(self.asked)} asked (quorum {self.cfg.min_agents})")
        if self.steps is None:
            return self._trial(ids, float(np.mean([received[a].rows[0, 0] for a in ids])))
        gains = np.mean([received[a].rows[0] for a in ids], axis=0)
        kls = np.mean([received[a].rows[1] for a in ids], axis=0)
        limit = self.cfg.ls_kl_factor * self.cfg.delta
        for j, (s, gain, kl) in enumerate(zip(self.steps, gains, kls)):
            if kl <= limit and gain > 0.0:
                return Step(self.theta + s * self.y, float(s), "", float(kl), float(gain), j + 1,
                            self.cfg.ls_backtrack ** j)
        return self._stay(f"line search: none of {len(self.steps)} steps kept KL <= {limit:g} with a "
                          f"positive gain (at the smallest: KL {kls[-1]:.3g}, gain {gains[-1]:.3g})",
                          tries=len(self.steps))

    def _trial(self, ids: list[int], c: float) -> Outcome:
        if not math.isfinite(c) or c <= 0.0:
            return self._stay(f"line search: curvature y^T H y = {c:.3g} is not positive")
        s_max = self.cfg.eta * math.sqrt(2.0 * self.cfg.delta / c)
        self.steps = s_max * self.cfg.ls_backtrack ** np.arange(self.cfg.ls_steps)
        self.asked = ids
        return Ask(make("trial", self.cfg.algo, self.round, self.steps, agents=_ids(ids)), "lsgain", ids,
                   self.cfg.ls_steps)

    def _stay(self, why: str, tries: int = 0) -> Step:
        return Step(self.theta.copy(), 0.0, why, 0.0, math.nan, tries, 0.0)


STEP_RULES = {"linesearch": LineSearch, "paper": PaperStep}


def _ids(agents: list[int]) -> str:
    return ",".join(map(str, agents))
