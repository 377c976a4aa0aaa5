"""Command-line overrides of the frozen configs: ``--set SECTION.FIELD=VALUE`` and named presets.

    python evaluate.py --set robot.wheel_radius=0.15 --set world.dt=0.2
    python evaluate.py --preset paper-fit

A section is one config dataclass of :mod:`cbf_gym.config` (:data:`SECTIONS`):
``world``, ``robot``, ``shield``, ``nominal``, ``dwa``, ``apf``; a config nested in
one is reached through it (``shield.lookahead.route_memory=false``). A value is
parsed by its field's type (``float``, ``int``, ``bool``, ``str``, a
comma-separated ``tuple``, ``none`` for an optional field) and then checked by
the dataclass's own ``__post_init__``. An unknown section or field is a
``ValueError`` listing the valid ones; a value that does not parse or that
the dataclass refuses, a ``ValueError`` naming the override.

Each parameter still has one source: ``world.d_min`` and ``world.dt`` are
the shields' and agents' D_min and control period too (``shield.d_min`` is not
a key), and a DCBF agent's ``shield.mode`` is the agent itself (``--agents``,
``train.py --shield``), so it is not a key either.

A preset (:data:`PRESETS`) is a named tuple of overrides; explicit ``--set``
items apply after it and win. :meth:`Overrides.record` is what a result
stores to say how it was made.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from cbf_gym.config import APFConfig, DWAConfig, NominalConfig, RobotConfig, ShieldConfig, WorldConfig

__all__ = ["SECTIONS", "PRESETS", "EXCLUDED", "Overrides", "parse_overrides", "from_record", "valid_keys"]

#: The config dataclass of every section.
SECTIONS: dict[str, type] = {
    "world": WorldConfig,
    "robot": RobotConfig,
    "shield": ShieldConfig,
    "nominal": NominalConfig,
    "dwa": DWAConfig,
    "apf": APFConfig,
}

#: Fields that are not keys, and why.
EXCLUDED: dict[str, str] = {
    "shield.d_min": "D_min has one source, the world: use world.d_min",
    "shield.mode": "the mode is the agent's (evaluate.py --agents) or the shield's (train.py --shield)",
    "world.reward": "the reward terms are train.py's --reward-* flags",
}

#: Named sets of overrides. ``paper-fit``: within everything the paper states (Sec. 5.1: wheel limit "10",
#: humans at about 1 m/s; it gives no wheel radius, dt, D_min, gamma or K_s), the point closest to its Sec. 5
#: step pattern with the faithful D (paper_d) that a grid search found (experiments/sensitivity.py --design fit,
#: fit-local, 243 points, best at K_s 1; then K_s 1.1 from the study's neighbourhood, the one point with the
#: whole pattern): D&V robot 0 at 60 steps against D's 84 (paper 60 / 80), robot 1 at 48 against 46 (paper 78
#: with both), D&V never below D_min. Chosen by fit, not measured; docs/reproduction.md, "paper-fit".
PRESETS: dict[str, tuple[str, ...]] = {
    "paper-fit": ("robot.wheel_radius=0.2", "world.dt=0.2", "world.human_speed_scale=1.0", "world.d_min=0.6",
                  "shield.gamma=0.7", "nominal.k_s=1.1"),
}


def _fields(section: str) -> dict[str, Any]:
    """``{FIELD: type}`` of a section; a field that is itself a config dataclass (``shield.lookahead``) gives
    its own fields as ``FIELD.SUBFIELD``."""
    cls = SECTIONS[section]
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f"{section}.{f.name}" in EXCLUDED:
            continue
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            sub = typing.get_type_hints(kind)
            out.update({f"{f.name}.{g.name}": sub[g.name] for g in dataclasses.fields(kind)})
        else:
            out[f.name] = kind
    return out


def valid_keys(section: str | None = None) -> list[str]:
    """Every ``SECTION.FIELD`` key (of one section, or all)."""
    names = [section] if section is not None else list(SECTIONS)
    return [f"{s}.{name}" for s in names for name in _fields(s)]


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _parse(key: str, text: str, kind: Any) -> Any:
    """``text`` as a value of type ``kind`` (the field's annotation); ``ValueError`` naming ``key`` otherwise."""
    args = typing.get_args(kind)
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):  # X | None
        if text.strip().lower() == "none" and type(None) in args:
            return None
        (kind,) = [a for a in args if a is not type(None)]
        return _parse(key, text, kind)
    try:
        if origin is tuple:
            item = args[0]
            parts = [p for p in text.strip().strip("()[]").split(",") if p.strip()]
            return tuple(_parse(key, p, item) for p in parts)
        if kind is bool:
            low = text.strip().lower()
            if low in _TRUE:
                return True
            if low in _FALSE:
                return False
            raise ValueError("expected true or false")
        if kind is int:
            return int(text.strip())
        if kind is float:
            value = float(text.strip())
            if not math.isfinite(value):
                raise ValueError("expected a finite number")
            return value
        if kind is str:
            return text.strip()
    except ValueError as exc:
        raise ValueError(f"--set {key}={text!r}: not a valid {getattr(kind, '__name__', kind)} ({exc})") from None
    raise ValueError(f"--set {key}: fields of type {kind} cannot be set from the command line")


@dataclass(frozen=True)
class Overrides:
    """Parsed overrides: ``values`` maps ``SECTION.FIELD`` to a typed value; ``preset`` the preset used, if any.

    Build with :func:`parse_overrides`; :meth:`apply` makes a section's config.
    """

    values: tuple[tuple[str, Any], ...] = ()
    preset: str | None = None

    def section(self, section: str) -> dict[str, Any]:
        """The overridden fields of ``section``, by name."""
        if section not in SECTIONS:
            raise ValueError(f"unknown config section {section!r}; valid sections: {', '.join(SECTIONS)}")
        return {key.split(".", 1)[1]: value for key, value in self.values if key.split(".", 1)[0] == section}

    def apply(self, section: str, base: Any = None) -> Any:
        """``base`` (default: the section's defaults) with this section's overrides, validated by the dataclass."""
        base = SECTIONS[section]() if base is None else base
        if not isinstance(base, SECTIONS[section]):
            raise ValueError(f"section {section!r} applies to a {SECTIONS[section].__name__}, got {base!r}")
        fields = self.section(section)
        if not fields:
            return base
        flat = {k: v for k, v in fields.items() if "." not in k}
        for key, value in fields.items():  # FIELD.SUBFIELD: the nested config with its own overrides
            if "." in key:
                outer, inner = key.split(".", 1)
                flat.setdefault(outer, {})[inner] = value
        try:
            for outer, inner in list(flat.items()):
                if isinstance(inner, dict):
                    flat[outer] = dataclasses.replace(getattr(base, outer), **inner)
            return dataclasses.replace(base, **flat)
        except (ValueError, TypeError) as exc:
            given = ", ".join(f"{section}.{k}={v!r}" for k, v in fields.items())
            raise ValueError(f"--set {given}: {exc}") from None

    def as_dict(self) -> dict[str, Any]:
        """``{"SECTION.FIELD": value}`` (JSON-friendly: tuples as lists)."""
        return {key: list(value) if isinstance(value, tuple) else value for key, value in self.values}

    def record(self) -> dict[str, Any]:
        """What a result stores: the preset's name and every override in force (preset's and explicit)."""
        return {"preset": self.preset, "overrides": self.as_dict()}

    def __bool__(self) -> bool:
        return bool(self.values)


def parse_overrides(items: Iterable[str] = (), preset: str | None = None) -> Overrides:
    """``["SECTION.FIELD=VALUE", ...]`` (after ``preset``'s, which they override) -> validated :class:`Overrides`.

    Raises:
        ValueError: an unknown preset, section or field (listing the valid ones), an item without ``=``,
            a value that does not parse, or a config the dataclass refuses (naming the override).
    """
    if preset is not None and preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}")
    values: dict[str, Any] = {}
    for item in [*(PRESETS[preset] if preset else ()), *items]:
        if not isinstance(item, str) or "=" not in item:
            raise ValueError(f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. world.dt=0.2")
        key, text = item.split("=", 1)
        key = key.strip()
        section, _, name = key.partition(".")
        if section not in SECTIONS:
            raise ValueError(f"--set {item!r}: unknown section {section!r}; valid sections: {', '.join(SECTIONS)}")
        if key in EXCLUDED:
            raise ValueError(f"--set {item!r}: {key} is not a key ({EXCLUDED[key]})")
        fields = _fields(section)
        if name not in fields:
            raise ValueError(f"--set {item!r}: unknown field {name!r} of {section}; valid keys: "
                             f"{', '.join(valid_keys(section))}")
        values.pop(key, None)  # a later item wins, and takes the later place
        values[key] = _parse(key, text, fields[name])
    overrides = Overrides(tuple(values.items()), preset)
    for section in SECTIONS:  # every section's config is built once here, so a bad value fails now
        overrides.apply(section)
    return overrides


def from_record(record: Mapping[str, Any]) -> Overrides:
    """The :class:`Overrides` of a stored :meth:`Overrides.record` (its values re-parsed and re-validated)."""
    items = [f"{k}={','.join(map(str, v)) if isinstance(v, list) else v}" for k, v in record.get("overrides", {}).items()]
    parsed = parse_overrides(items)
    return Overrides(parsed.values, record.get("preset"))
