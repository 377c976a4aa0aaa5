"""Controllers and policies behind one interface (:class:`agents.base.Agent`).

Make one by name with :func:`make_agent`:

==================  ==========================================================
``paper``           nominal eq. 7 + ``threat`` DCBF QP + DCLF ("DCBF (D&V)")
``proximity``       nominal + closest-pair DCBF QP + DCLF ("DCBF (D)")
``ours``            nominal + the QP in ``SafetyShield``'s default mode + DCLF
                    (``cbf_gym.modes.DEFAULT_MODE``, ``docs/design.md``)
``blend``, ``all``  nominal + the QP in that shield mode
``dwa_apf``         DWA for the platform + APF for the arm (paper ref. 41)
``nominal``         eq. 7 alone, no safety
``random``          uniform actions within the limits
``predictive``      nominal + the predictive shield (horizon DCBF, issue 14) + DCLF
``chase``           full speed at the nearest human's pelvis (adversarial)
``bangbang``        every wheel and joint at +-its limit, random signs (adversarial)
``sb3:<path>``      a saved Stable-Baselines3 model (``.zip``)
==================  ==========================================================

A trained model (``sb3:<path>`` or a name of ``models/``) runs through the
shield it was trained with. ``<model>@<mode>`` runs it through the shield
``mode`` instead (``none``: without one), e.g. ``ppo_reach@threat``.
"""

from __future__ import annotations

from typing import Any, Callable

from agents.adversarial import BangBangAgent, ChaseAgent
from agents.base import Agent
from agents.classical import DCBFAgent, NominalAgent, RandomAgent
from cbf_gym.modes import DEFAULT_MODE, SHIELD_MODES

__all__ = ["Agent", "make_agent", "AGENT_NAMES"]


def _ours(robot_index: int, **kw: Any) -> Agent:
    agent = DCBFAgent(robot_index, mode=DEFAULT_MODE, **kw)
    agent.name = "ours"
    return agent


def _dwa_apf(robot_index: int, **kw: Any) -> Agent:
    from agents.dwa_apf import DWAAPFAgent

    return DWAAPFAgent(robot_index, **kw)


_FACTORIES: dict[str, Callable[..., Agent]] = {
    "paper": lambda i, **kw: DCBFAgent(i, mode="threat", **kw),
    "proximity": lambda i, **kw: DCBFAgent(i, mode="proximity", **kw),
    "ours": _ours,
    "blend": lambda i, **kw: DCBFAgent(i, mode="blend", **kw),
    "all": lambda i, **kw: DCBFAgent(i, mode="all", **kw),
    "predictive": lambda i, **kw: DCBFAgent(i, mode="predictive", **kw),
    "dwa_apf": _dwa_apf,
    "nominal": lambda i, **kw: NominalAgent(i, **kw),
    "random": lambda i, **kw: RandomAgent(i, **kw),
    "chase": lambda i, **kw: ChaseAgent(i, **kw),
    "bangbang": lambda i, **kw: BangBangAgent(i, **kw),
}

AGENT_NAMES = tuple(_FACTORIES) + ("sb3:<path>",)


def make_agent(name: str, robot_index: int = 0, **kwargs: Any) -> Agent:
    """Build the agent called ``name`` for robot ``robot_index``."""
    if not isinstance(name, str):
        raise ValueError(f"agent name must be a string, got {name!r}")
    if "@" in name and "/" not in name.rsplit("@", 1)[1]:  # (a path may hold an "@" of its own)
        model, mode = name.rsplit("@", 1)
        if mode not in ("none", *SHIELD_MODES):
            raise ValueError(f"agent {name!r}: unknown shield {mode!r}; known: none, {', '.join(SHIELD_MODES)}")
        if model in _FACTORIES:
            raise ValueError(f"agent {name!r}: '@<shield>' applies to trained models; {model!r} has its own QP")
        agent = make_agent(model, robot_index, shield=mode, **kwargs)
        agent.name = name
        return agent
    if name.startswith("sb3:"):
        from agents.sb3_agent import SB3Agent

        return SB3Agent(name[4:], robot_index=robot_index, **kwargs)
    try:
        factory = _FACTORIES[name]
    except KeyError:
        from agents.sb3_agent import MODEL_NAMES, SB3Agent

        if name in MODEL_NAMES:
            return SB3Agent(MODEL_NAMES[name], robot_index=robot_index, **kwargs)
        known = ", ".join(list(AGENT_NAMES) + sorted(MODEL_NAMES))
        raise ValueError(f"unknown agent {name!r}; known agents: {known}") from None
    return factory(robot_index, **kwargs)
