"""Controllers and policies behind one interface (:class:`agents.base.Agent`).

Make one by name with :func:`make_agent`:

=====================  =======================================================
``paper``              nominal eq. 7 + ``threat`` DCBF QP + DCLF ("DCBF (D&V)")
``paper_d``            nominal + closest-pair DCBF QP, humans static at the current
                       moment + DCLF (the paper's "DCBF (D)", Sec. 5; mode
                       ``proximity_static``)
``proximity``          nominal + closest-pair DCBF QP with the humans' velocity
                       + DCLF (our variant of "DCBF (D)", stronger than the paper's)
``ours``               nominal + the product's default shield
                       (``shield_config("default")``: the look-ahead search steers,
                       ``per_body_margin``'s rows project, passive rows) + DCLF
                       (``docs/design.md``, ``docs/safety.md``)
``reactive``           ``ours`` without the search: ``per_body_margin`` + passive
                       rows + DCLF (the default before the search)
``<mode>``             any shield mode by name (:data:`cbf_gym.modes.SHIELD_MODES`:
                       ``blend``, ``all``, ...): nominal + that mode's QP, without
                       passive rows, + DCLF
``dwa_apf``            DWA for the platform + APF for the arm (paper ref. 41)
``nominal``            eq. 7 alone, no safety
``random``             uniform actions within the limits
``chase``              full speed at the nearest human's pelvis (adversarial)
``bangbang``           every wheel and joint at +-its limit, random signs (adversarial)
``sb3:<path>``         a saved Stable-Baselines3 model (``.zip``), through the shield it was trained with
``rllib:<path>``       a ``train_rllib.py`` run (or its RLlib checkpoint), one RL module per robot or
                       shared, through the shield it was trained with
``<agent>@<shield>``   an agent without a QP of its own (scripted or learned) through the shield
                       ``<shield>`` (:data:`cbf_gym.shield.SHIELD_NAMES`: ``none``, ``default`` or a
                       mode), e.g. ``chase@default``, ``nominal@threat``, ``ppo_reach@threat``
=====================  =======================================================

The committed models of ``models/`` are known by name (``ppo_reach``, ...).

``make_agent(name, overrides=...)`` builds the agent from the configs of
``--set`` (:class:`cbf_gym.overrides.Overrides`): a DCBF agent from its
``shield`` (over the agent's own settings, :func:`dcbf_settings`), ``nominal``
and ``robot`` sections, ``dwa_apf`` from ``dwa``, ``apf`` and ``robot``, the
others from ``robot``; a shield of ``@<shield>`` (or a model's) from
``shield`` over :func:`cbf_gym.shield.shield_config`'s. The world's sections
(``dt``, ``d_min``) reach every agent through the world it runs in.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

from agents.adversarial import BangBangAgent, ChaseAgent
from agents.base import Agent
from agents.classical import DCBFAgent, NominalAgent, RandomAgent
from agents.shielded import ShieldedAgent, through_shield
from cbf_gym.config import ShieldConfig
from cbf_gym.modes import SHIELD_MODES
from cbf_gym.overrides import Overrides
from cbf_gym.shield import SHIELD_NAMES, shield_config

__all__ = ["Agent", "ShieldedAgent", "make_agent", "dcbf_settings", "AGENT_NAMES", "DCBF_AGENTS"]

#: The DCBF agents named other than their mode: (mode, passive rows). Each adds the DCLF row; ``ours`` is
#: the product's shield (:func:`dcbf_settings`).
_NAMED_DCBF: dict[str, tuple[str, bool]] = {
    "paper": ("threat", False),
    "paper_d": ("proximity_static", False),
    "proximity": ("proximity", False),
    "reactive": ("per_body_margin", True),
}

#: Agents with a QP of their own (nominal eq. 7 through a DCBF shield): ``paper``, ..., and every mode's name.
DCBF_AGENTS = ("paper", "paper_d", "proximity", "ours", "reactive",
               *(m for m in SHIELD_MODES if m not in ("ours", *_NAMED_DCBF)))


def dcbf_settings(name: str) -> ShieldConfig:
    """The shield settings of DCBF agent ``name``, each named (not :class:`ShieldConfig`'s defaults).

    ``ours``: the product's shield plus the DCLF row; ``paper``, ``paper_d``, ``proximity``: their mode
    without passive rows; ``reactive``: ``per_body_margin`` with passive rows; a mode's name: that mode
    without passive rows. All with the DCLF row.
    """
    if name == "ours":
        return replace(shield_config("default"), use_dclf=True)
    if name in _NAMED_DCBF:
        mode, passive = _NAMED_DCBF[name]
    elif name in SHIELD_MODES:
        mode, passive = name, False
    else:
        raise ValueError(f"{name!r} is not a DCBF agent; known: {', '.join(DCBF_AGENTS)}")
    return ShieldConfig(mode=mode, passive=passive, use_dclf=True)


def _dwa_apf(robot_index: int, **kw: Any) -> Agent:
    from agents.dwa_apf import DWAAPFAgent

    return DWAAPFAgent(robot_index, **kw)


#: Agents without a QP of their own (``<agent>@<shield>`` puts them through one).
_SCRIPTED: dict[str, Callable[..., Agent]] = {
    "dwa_apf": _dwa_apf,
    "nominal": NominalAgent,
    "random": RandomAgent,
    "chase": ChaseAgent,
    "bangbang": BangBangAgent,
}

AGENT_NAMES = DCBF_AGENTS + tuple(_SCRIPTED) + ("sb3:<path>", "rllib:<path>", "<agent>@<shield>")

#: The config sections (``cbf_gym.overrides.SECTIONS``) each agent is built from; the others do not concern it.
_CONFIG_SECTIONS: dict[str, tuple[str, ...]] = {
    **{name: ("shield", "nominal", "robot") for name in DCBF_AGENTS},
    "nominal": ("nominal", "robot"),
    "dwa_apf": ("dwa", "apf", "robot"),
}


def _config_kwargs(name: str, overrides: Overrides | None) -> dict[str, Any]:
    """The keyword arguments that hand ``overrides``'s sections to agent ``name`` (only the overridden ones;
    a DCBF agent's ``shield`` over its own settings)."""
    if overrides is None or not overrides:
        return {}
    sections = _CONFIG_SECTIONS.get(name, ("robot",))
    return {section: overrides.apply(section, dcbf_settings(name) if section == "shield" else None)
            for section in sections if overrides.section(section)}


def _split_shield(name: str) -> tuple[str, str | None]:
    """``(agent, shield)`` of ``<agent>@<shield>``; ``(name, None)`` without (a path may hold an ``@``)."""
    if "@" in name and "/" not in name.rsplit("@", 1)[1]:
        agent, shield = name.rsplit("@", 1)
        return agent, shield
    return name, None


def _learned(name: str, robot_index: int, **kwargs: Any) -> Agent | None:
    """The learned policy ``name`` (``sb3:``, ``rllib:``, a committed model), unshielded; None if it is none."""
    if name.startswith("sb3:"):
        from agents.sb3_agent import SB3Agent

        return SB3Agent(name[4:], robot_index=robot_index, make_base=make_agent, **kwargs)
    if name.startswith("rllib:"):
        from agents.rllib_agent import RLlibAgent

        return RLlibAgent(name[6:], robot_index=robot_index, **kwargs)
    from agents.sb3_agent import MODEL_NAMES, SB3Agent

    if name in MODEL_NAMES:
        return SB3Agent(MODEL_NAMES[name], robot_index=robot_index, make_base=make_agent, **kwargs)
    return None


def _unknown(name: str) -> ValueError:
    from agents.sb3_agent import MODEL_NAMES

    known = ", ".join(list(AGENT_NAMES) + sorted(MODEL_NAMES))
    return ValueError(f"unknown agent {name!r}; known agents: {known}")


def make_agent(name: str, robot_index: int = 0, overrides: Overrides | None = None, **kwargs: Any) -> Agent:
    """Build the agent called ``name`` for robot ``robot_index``, from the configs of ``overrides`` if given.

    ``kwargs`` go to the agent's constructor (``robot``, ``nominal``, ``shield`` for a DCBF agent, ...);
    ``predictor`` to its shield (a DCBF agent's, or the one of ``@<shield>`` or of a learned model).
    Unknown names, unknown shields and a shield asked of an agent with its own QP are ``ValueError``\\ s.
    """
    if not isinstance(name, str):
        raise ValueError(f"agent name must be a string, got {name!r}")
    policy_name, shield = _split_shield(name)
    if shield is not None:
        if shield not in SHIELD_NAMES:
            raise ValueError(f"agent {name!r}: unknown shield {shield!r}; known: {', '.join(SHIELD_NAMES)}")
        inner = _split_shield(policy_name)[0]
        if policy_name in DCBF_AGENTS or inner != policy_name:
            raise ValueError(f"agent {name!r}: {policy_name!r} has its own QP; ask for 'nominal@{shield}' to put "
                             f"the nominal controller through shield {shield!r}"
                             + (f" (or '{inner}@{shield}')" if inner != policy_name else ""))
    kwargs = {**_config_kwargs(policy_name, overrides), **kwargs}
    if policy_name in DCBF_AGENTS:
        kwargs.setdefault("shield", dcbf_settings(policy_name))
        return DCBFAgent(robot_index, shield=kwargs.pop("shield"), name=policy_name, **kwargs)
    predictor = kwargs.pop("predictor", None)
    if policy_name in _SCRIPTED:
        policy = _SCRIPTED[policy_name](robot_index, **kwargs)
        if shield is None:
            if predictor is not None:
                raise ValueError(f"agent {name!r} has no shield to take a predictor; ask for '{name}@default'")
            return policy
    else:
        policy = _learned(policy_name, robot_index, **kwargs)
        if policy is None:
            raise _unknown(policy_name)
        shield = shield or policy.trained_shield  # a learned model: the shield it was trained with
    return through_shield(policy, shield, name=name, overrides=overrides, robot=kwargs.get("robot"),
                          predictor=predictor)
