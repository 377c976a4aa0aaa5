"""Controllers and policies behind one interface (:class:`agents.base.Agent`).

Make one by name with :func:`make_agent`:

==================  ==========================================================
``paper``           nominal eq. 7 + ``threat`` DCBF QP + DCLF ("DCBF (D&V)")
``paper_d``         nominal + closest-pair DCBF QP, humans static at the current
                    moment + DCLF (the paper's "DCBF (D)", Sec. 5; mode
                    ``proximity_static``)
``proximity``       nominal + closest-pair DCBF QP with the humans' velocity
                    + DCLF (our variant of "DCBF (D)", stronger than the paper's)
``ours``            nominal + ``SafetyShield``'s default: mode
                    ``cbf_gym.modes.DEFAULT_MODE`` (``predictive``: the space-time
                    search steers, ``per_body_margin``'s rows project) with
                    passive safety, + DCLF (``docs/design.md``, ``docs/safety.md``)
``reactive``        ``ours`` without the search: ``per_body_margin`` + passive
                    rows + DCLF (the default before issue 14's search)
``blend``, ``all``  nominal + the QP in that shield mode
``dwa_apf``         DWA for the platform + APF for the arm (paper ref. 41)
``nominal``         eq. 7 alone, no safety
``random``          uniform actions within the limits
``predictive``      ``ours`` without passive rows
``chase``           full speed at the nearest human's pelvis (adversarial)
``bangbang``        every wheel and joint at +-its limit, random signs (adversarial)
``sb3:<path>``      a saved Stable-Baselines3 model (``.zip``)
``rllib:<path>``    a ``train_rllib.py`` run (or its RLlib checkpoint), one RL module per robot or shared
==================  ==========================================================

``make_agent(name, overrides=...)`` builds the agent from the configs of
``--set`` (:class:`cbf_gym.overrides.Overrides`): a DCBF agent from its
``shield`` (over ``ShieldConfig(use_dclf=True)``, the mode its own), ``nominal``
and ``robot`` sections, ``dwa_apf`` from ``dwa``, ``apf`` and ``robot``, the others from
``robot``; the world's sections (``dt``, ``d_min``) reach every agent through
the world it runs in.

A trained model (``sb3:<path>``, ``rllib:<path>`` or a name of ``models/``) runs through the
shield it was trained with. ``<model>@<mode>`` runs it through the shield
``mode`` instead (``none``: without one), e.g. ``ppo_reach@threat``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

from agents.adversarial import BangBangAgent, ChaseAgent
from agents.base import Agent
from agents.classical import DCBFAgent, NominalAgent, RandomAgent
from cbf_gym.config import ShieldConfig
from cbf_gym.modes import DEFAULT_MODE, SHIELD_MODES
from cbf_gym.overrides import Overrides

__all__ = ["Agent", "make_agent", "AGENT_NAMES"]


def _ours(robot_index: int, shield: ShieldConfig | None = None, **kw: Any) -> Agent:
    # The product's shield: the default mode with passive safety (cbf_gym.shield.shield_config, docs/safety.md).
    shield = replace(shield or ShieldConfig(use_dclf=True), passive=True)
    agent = DCBFAgent(robot_index, mode=DEFAULT_MODE, shield=shield, **kw)
    agent.name = "ours"
    return agent


def _reactive(robot_index: int, shield: ShieldConfig | None = None, **kw: Any) -> Agent:
    # The product's shield before issue 14's search: per_body_margin's one-step rows with passive rows.
    shield = replace(shield or ShieldConfig(use_dclf=True), passive=True)
    agent = DCBFAgent(robot_index, mode="per_body_margin", shield=shield, **kw)
    agent.name = "reactive"
    return agent


def _paper_d(robot_index: int, **kw: Any) -> Agent:
    agent = DCBFAgent(robot_index, mode="proximity_static", **kw)
    agent.name = "paper_d"
    return agent


def _dwa_apf(robot_index: int, **kw: Any) -> Agent:
    from agents.dwa_apf import DWAAPFAgent

    return DWAAPFAgent(robot_index, **kw)


_FACTORIES: dict[str, Callable[..., Agent]] = {
    "paper": lambda i, **kw: DCBFAgent(i, mode="threat", **kw),
    "paper_d": _paper_d,
    "proximity": lambda i, **kw: DCBFAgent(i, mode="proximity", **kw),
    "ours": _ours,
    "blend": lambda i, **kw: DCBFAgent(i, mode="blend", **kw),
    "all": lambda i, **kw: DCBFAgent(i, mode="all", **kw),
    "predictive": lambda i, **kw: DCBFAgent(i, mode="predictive", **kw),
    "reactive": _reactive,
    "dwa_apf": _dwa_apf,
    "nominal": lambda i, **kw: NominalAgent(i, **kw),
    "random": lambda i, **kw: RandomAgent(i, **kw),
    "chase": lambda i, **kw: ChaseAgent(i, **kw),
    "bangbang": lambda i, **kw: BangBangAgent(i, **kw),
}

AGENT_NAMES = tuple(_FACTORIES) + ("sb3:<path>", "rllib:<path>")

_DCBF_SECTIONS = ("shield", "nominal", "robot")
#: The config sections (``cbf_gym.overrides.SECTIONS``) each agent is built from; the others do not concern it.
_CONFIG_SECTIONS: dict[str, tuple[str, ...]] = {
    **{name: _DCBF_SECTIONS
       for name in ("paper", "paper_d", "proximity", "ours", "reactive", "predictive", "blend", "all")},
    "nominal": ("nominal", "robot"),
    "dwa_apf": ("dwa", "apf", "robot"),
}


def _config_kwargs(name: str, overrides: Overrides | None) -> dict[str, Any]:
    """The keyword arguments that hand ``overrides``'s sections to agent ``name`` (only the overridden ones)."""
    if overrides is None or not overrides:
        return {}
    sections = _CONFIG_SECTIONS.get(name, ("robot",))
    bases = {"shield": ShieldConfig(use_dclf=True)}  # a DCBF agent's own default (agents.classical.DCBFAgent)
    return {section: overrides.apply(section, bases.get(section)) for section in sections
            if overrides.section(section)}


def make_agent(name: str, robot_index: int = 0, overrides: Overrides | None = None, **kwargs: Any) -> Agent:
    """Build the agent called ``name`` for robot ``robot_index``, from the configs of ``overrides`` if given."""
    if not isinstance(name, str):
        raise ValueError(f"agent name must be a string, got {name!r}")
    kwargs = {**_config_kwargs(name, overrides), **kwargs}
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
    if name.startswith("rllib:"):
        from agents.rllib_agent import RLlibAgent

        return RLlibAgent(name[6:], robot_index=robot_index, **kwargs)
    try:
        factory = _FACTORIES[name]
    except KeyError:
        from agents.sb3_agent import MODEL_NAMES, SB3Agent

        if name in MODEL_NAMES:
            return SB3Agent(MODEL_NAMES[name], robot_index=robot_index, **kwargs)
        known = ", ".join(list(AGENT_NAMES) + sorted(MODEL_NAMES))
        raise ValueError(f"unknown agent {name!r}; known agents: {known}") from None
    return factory(robot_index, **kwargs)
