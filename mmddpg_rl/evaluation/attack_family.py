"""The attack protocol's worst case: the trained attacker and a family of simple
state-feedback attackers, and the strongest of them per policy and bound (docs/attack.md,
"The worst case").

A trained attacker is only as strong as its training found; a one-line rule that pushes
where it obviously hurts can beat it (issue 32). So the protocol also plays the task's
*family* (``attack_family`` in ``conf/env/<task>.yaml``, :class:`~mmddpg_rl.envs.specs.
FamilyMember`): each step a member computes a direction ``d`` from the current state (body
positions of the batched physics, as the observation reads them) and pushes with
``bound · sign(d)`` on every pushed axis, the corner of the box ``[-bound, bound]^d`` that
pushes furthest along ``d``: the full bound, the trained attacker's box. Kinds:

- ``away``: ``d = Σ weight · (x_from − x_to) / |x_from − x_to|`` over the member's terms
  (one term: push ``from`` away from ``to``; the cost's distance terms with its weights:
  along the cost's gradient in those bodies' positions);
- ``against_velocity`` / ``along_velocity``: ``d = ∓ (x_t − x_{t−1})``, the body's motion
  over the last env step (none on the first step of an episode: no force then).

The *worst case* of a policy at a bound is the attacker with the highest mean discounted
cost over the evaluation episodes, among each trained attacker seed and each member (an
adversary picks one attacker, not the worst of each episode). Its episodes are the
``worst`` condition's; ``worst_of`` names it (``attacker_seed<k>`` or the member's name).
All play the protocol's episodes (same reset seeds, the same blocks of episodes), so a
member's costs are deterministic in the policy and the bound.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..envs.specs import FamilyMember, TaskSpec
from ..errors import bad_value

WORST = "worst"


def trained_name(seed: int) -> str:
    return f"attacker_seed{int(seed)}"


class FamilyForces:
    """A task's family compiled against a batched engine: body ids resolved (an unknown
    body is one error line naming it and what the model has), the pushed axes."""

    def __init__(self, task: TaskSpec, physics, members: tuple[FamilyMember, ...] | None = None):
        model = physics.model(0)
        names = [model.body(i).name for i in range(model.nbody)]
        self.members = task.family if members is None else members

        def body_id(member: FamilyMember, name: str) -> int:
            if name not in names:
                raise bad_value(f"env.attack_family[{member.name}]", name,
                                f"a body of {task.gym_id}: one of {names}")
            return names.index(name)

        self._ids = {m.name: ([(body_id(m, t.source), body_id(m, t.target), t.weight)
                               for t in m.terms],
                              body_id(m, m.body) if m.body else -1) for m in self.members}
        self.axes = [list(site.axis_ids) for site in task.forces]
        self.force_dim = task.force_dim
        self.physics = physics
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        self._prev = None

    def direction(self, member: FamilyMember, xpos: np.ndarray) -> np.ndarray:
        """``d`` ``[rows, 3]`` of ``member`` at positions ``xpos`` ``[rows, nbody, 3]``."""
        terms, body = self._ids[member.name]
        if member.kind == "away":
            d = np.zeros((len(xpos), 3))
            for src, dst, w in terms:
                v = xpos[:, src] - xpos[:, dst]
                norm = np.linalg.norm(v, axis=1, keepdims=True)
                d += w * np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)
            return d
        if self._prev is None or len(self._prev) != len(xpos):
            return np.zeros((len(xpos), 3))
        v = xpos[:, body] - self._prev[:, body]
        return -v if member.kind == "against_velocity" else v

    def forces(self, member: FamilyMember, bound: float, t: int) -> np.ndarray:
        """The forces ``[rows, force_dim]`` of the running episodes at step ``t``."""
        n = self.physics.running
        if t == 0:
            self._prev = None
            return np.zeros((n, self.force_dim))  # no state observed through the engine yet
        xpos = np.array(self.physics.body_positions())
        d = self.direction(member, xpos)
        self._prev = xpos
        return np.concatenate([bound * np.sign(d[:, ax]) for ax in self.axes], axis=1)


def family_conditions(task: TaskSpec) -> tuple[str, ...]:
    return tuple(m.name for m in task.family)


def with_worst(episodes: pd.DataFrame, names: tuple[str, ...]) -> pd.DataFrame:
    """``episodes`` (one bound's: per policy, condition, attacker seed, episode) with the
    ``worst`` condition's rows added and a ``worst_of`` column (the attacker each row's
    episodes are from: its own condition, or for ``worst`` the strongest attacker)."""
    e = episodes[episodes.condition != WORST].copy()
    e["worst_of"] = e["condition"].astype(str)
    trained = e.condition == "attacker"
    e.loc[trained, "worst_of"] = [trained_name(s) for s in e.loc[trained, "attacker_seed"]]
    candidates = e[trained | e.condition.isin(names)]
    if candidates.empty:
        return e
    means = candidates.groupby(["policy", "worst_of"], sort=False)["cost"].mean()
    rows = []
    for policy, g in means.groupby(level=0, sort=False):
        best = g.droplevel(0)
        # ties (exactly equal means) go to the first in the table's order: trained first
        choice = best.index[int(np.argmax(best.to_numpy()))]
        rows.append(candidates[(candidates.policy == policy) & (candidates.worst_of == choice)]
                    .assign(condition=WORST))
    e["worst_of"] = e["condition"].astype(str)  # back to the row's own condition
    out = pd.concat([e, *rows], ignore_index=True)
    return out


def worst_of(table: pd.DataFrame) -> pd.Series:
    """The ``worst_of`` of each (policy, bound)'s ``worst`` row of an attack table."""
    w = table[table.condition == WORST]
    return w.set_index([c for c in ("bound", "policy") if c in w])["worst_of"]
