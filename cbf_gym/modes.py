r"""The shield modes, one entry each: which pairs get a row, which barrier, which margin.

A mode of the DCBF QP (spec section 3, "Shield modes") is three choices:

- **pairs**: which (robot object, obstacle segment) pairs get a DCBF row
  (:mod:`cbf_gym.shield.selection`):

  - ``closest``: per robot object the closest pair (eq. 36);
  - ``closest_threatened``: per object the closest pair and the most
    threatening pair (eqs. 36, 37; 29-31);
  - ``near``: every pair closer than ``ShieldConfig.detection_distance``;
  - ``per_body``: eqs. 36-37 per obstacle body within the detection distance;

- **barrier**: ``distance`` (one row per pair, :class:`~cbf_gym.core.barriers.DistanceBarrier`)
  or ``blended`` (per object the closest pair's row and the threatened pair's,
  weighted by :math:`\lambda_D = 1/(\bar k + 1)`, eqs. 32, 35,
  :class:`~cbf_gym.core.barriers.BlendedBarrier`);
- **margin**: ``none``, ``threat_decay`` (the row's decay rate divided by
  :math:`1 + g_\gamma k`) or ``threat_margin`` (the row's safe distance widened
  by :math:`\min(g_m k d, m_{max})`), :func:`cbf_gym.shield.selection.row_tightening`;
- **human_velocity**: whether a human's measured velocity :math:`V_h` enters
  the row's drift :math:`\Delta t\, n^T V_h` (``True``, spec section 3) or the
  humans are static at the current moment (``False``: the paper's "DCBF (D)",
  Sec. 5; a lost track's margin growth still counts, other robots keep their
  velocities).

:data:`MODES` is the one table: :class:`~cbf_gym.shield.filter.SafetyFilter`,
the numpy reference and the compiled kernels (:mod:`cbf_gym.kernels.rows`, through
the integer codes below) all read a mode's entry, and nothing dispatches on a
mode's name. Adding a mode is one entry here plus its tests.

This module is plain data: it imports nothing of the package, so the config,
the kernels and the selection can all read it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ShieldMode", "MODES", "SHIELD_MODES", "DEFAULT_MODE", "PAIR_CODES", "CUTOFF_PAIRS", "BARRIER_CODES",
           "MARGIN_CODES", "shield_mode"]

#: Integer codes the compiled kernels read (numba sees ints, not strings).
PAIR_CODES = {"closest": 0, "closest_threatened": 1, "near": 2, "per_body": 3}
#: The pair selections that keep only pairs (``near``) or bodies (``per_body``) within
#: ``ShieldConfig.detection_distance``; the others keep each object's closest pairs at any distance.
CUTOFF_PAIRS = ("near", "per_body")
BARRIER_CODES = {"distance": 0, "blended": 1}
MARGIN_CODES = {"none": 0, "threat_decay": 1, "threat_margin": 2}


@dataclass(frozen=True)
class ShieldMode:
    """One shield mode: its pair selection, barrier and margin (names of the code tables above)."""

    name: str
    pairs: str
    barrier: str = "distance"
    margin: str = "none"
    human_velocity: bool = True
    summary: str = ""
    #: A look-ahead search over the humans predicted ahead sets the platform's reference before the rows above
    #: project it (:func:`cbf_gym.lookahead.search.search_reference`, ``ShieldConfig.lookahead``).
    lookahead: bool = False

    def __post_init__(self) -> None:
        for field, table in (("pairs", PAIR_CODES), ("barrier", BARRIER_CODES), ("margin", MARGIN_CODES)):
            value = getattr(self, field)
            if value not in table:
                raise ValueError(f"shield mode {self.name!r}: unknown {field} {value!r}; known: {', '.join(table)}")
        if not isinstance(self.human_velocity, bool):
            raise ValueError(f"shield mode {self.name!r}: human_velocity must be a bool, got {self.human_velocity!r}")
        if self.barrier == "blended" and self.pairs != "closest":
            raise ValueError(f"shield mode {self.name!r}: the blended barrier mixes each object's closest pair "
                             "with its threatened pair, so its pairs must be 'closest'")

    @property
    def pair_code(self) -> int:
        return PAIR_CODES[self.pairs]

    @property
    def barrier_code(self) -> int:
        return BARRIER_CODES[self.barrier]

    @property
    def margin_code(self) -> int:
        return MARGIN_CODES[self.margin]


#: Every shield mode, by name.
MODES: dict[str, ShieldMode] = {m.name: m for m in (
    ShieldMode("threat", "closest_threatened",
               summary="the paper's DCBF (D&V): per object the closest and the most threatening pair"),
    ShieldMode("proximity", "closest",
               summary="per object the closest pair, human velocity in the row (our variant of DCBF (D))"),
    ShieldMode("proximity_static", "closest", human_velocity=False,
               summary="the paper's DCBF (D): per object the closest pair, humans static at the current moment"),
    ShieldMode("blend", "closest", barrier="blended",
               summary="per object one row, closest and threatened pair weighted by 1/(k+1) (eqs. 32, 35)"),
    ShieldMode("all", "near", summary="a row for every pair within the detection distance (a reference)"),
    ShieldMode("per_body", "per_body", summary="eqs. 36-37 per obstacle body within the detection distance"),
    ShieldMode("per_body_gamma", "per_body", margin="threat_decay",
               summary="per_body, each row's decay slowed by its threat index"),
    ShieldMode("per_body_margin", "per_body", margin="threat_margin",
               summary="per_body, each row's safe distance widened by its threat index"),
    ShieldMode("lookahead", "per_body", margin="threat_margin", lookahead=True,
               summary="the product's default: a search over the humans predicted 2 s ahead steers the reference "
                       "along the clearest way, then per_body_margin's rows project it"),
)}

#: Names of the shield modes, in table order.
SHIELD_MODES = tuple(MODES)

#: The mode of the product's shield (``ShieldConfig()``: ``SafetyShield(env)``, ``ParallelSafetyShield``,
#: ``train.py --shield default``, agent ``ours``): the space-time search over the humans' predicted 2 s steers
#: the reference, then per robot object *and per nearby body* the paper's closest and most threatening pair
#: get a row, each row's safe distance widened by its threat index (``per_body_margin``'s rows). Not the
#: paper's ``threat`` (the ``paper`` agent's): it leaves a converging second human without a row. Evidence:
#: ``docs/design.md``, "The default shield".
DEFAULT_MODE = "lookahead"


def shield_mode(name: str) -> ShieldMode:
    """The entry of mode ``name``; a ``ValueError`` listing the known modes otherwise."""
    try:
        return MODES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown shield mode {name!r}; known modes: {', '.join(SHIELD_MODES)}") from None
