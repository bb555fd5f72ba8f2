"""The settings of the Moving Prototypes tree, each declared once (``MovingConfig``), and the
layout of the kernels' settings arrays derived from those declarations (``KERNEL``).

A setting is one field of :class:`MovingConfig`: its type, its default, what it allows and,
when the compiled kernels read it, which of their arrays it goes to (``ints``, the int64
``settings`` array, or ``floats``, the head of the float64 ``fp`` array). From that one
declaration follow the constraints ``mpq run`` checks, the Hydra schema and ``--help``
(the field and the string under it), the log schema of a snapshot's config
(:mod:`mpq_cli.log.schemas`), the kernels' slot and option codes (``_tree/layout.py``, which
names each slot it reads from :data:`KERNEL`) and what :func:`~mpq_cli.approx._tree.allocate`
writes into the arrays. ``PrototypeTree`` and ``MovingPrototypes`` both take a
``MovingConfig``, so they have the same defaults.

This module imports no numba: the config layer and the log schemas read it without
compiling anything.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar

from mpq_cli.constraints import Constraint, Interval, Options, check, declared, setting

__all__ = ["KERNEL", "KernelLayout", "MovingConfig", "kernel_value"]

INT = "ints"
"""The kernels read the setting from the int64 ``settings`` array (an option as its index in
the declared options, a bool as 0 or 1)."""
FLOAT = "floats"
"""The kernels read the setting from the head of the float64 ``fp`` array."""


@dataclass
class MovingConfig:
    """Settings of the Moving Prototypes tree (``approx=moving``, and ``PrototypeTree``)."""

    capacity: int = setting(400, Interval(int, 0), INT)
    """N: the most prototypes held at any time (thesis 3.2); at least 2**d."""
    breaking_threshold: float = setting(0.05, Interval(float, 0), FLOAT)
    """b_th: updates with |delta| <= b_th never rupture (thesis 3.7, step 2; what they do
    instead is ``small_updates``). By default a fraction of the range of values written
    (``threshold_scale``; docs/decisions.md D39)."""
    merging_threshold: float = setting(0.03, Interval(float, 0), FLOAT)
    """m_th: face-sharing leaves merge when no lost prototype is further than m_th from the
    merged leaf's interpolation (so Q moves by at most m_th anywhere). By default a
    fraction of the range of values written, like b_th."""
    schedule: str = setting("constant", Options(("constant", "rising")), INT)
    """How b_th and m_th follow the fill ratio: "constant" or "rising"
    (th0 * (1 + schedule_gain * fill / (1 - fill + 1e-3)))."""
    schedule_gain: float = setting(1.0, Interval(float, 0), FLOAT)
    """Gain of the "rising" schedule."""
    merge_budget: int = setting(8, Interval(int, 0), INT)
    """Most merge attempts per update (0 disables merging), so an update never stalls."""
    initial_value: float = setting(0.0, Interval(float))
    """Q everywhere before learning (the thesis uses 0)."""
    threshold_scale: str = setting("range", Options(("absolute", "range")), INT)
    """"range" (the default): b_th and m_th are fractions of the range of values the tree
    has been asked to hold (the initial value and every target), so one setting fits Q in
    tens of thousands of dollars and Q in [-1, 0]; "absolute": they are in Q's units."""
    make_room: str = setting("local", Options(("local", "global")), INT)
    """How a rupture that does not fit makes room: "local" merges around the updated leaf and
    the round-robin cursor within m_th; "global" merges the cheapest pairs anywhere in the
    tree while each moves Q by less than the update's |delta|."""
    fallback: str = setting("spread", Options(("spread", "convex", "counts", "average")), INT)
    """How an update moves the corners of the leaf holding (s, a) when (s, a) is not one of
    them (small updates, the update after a rupture, and the one when no rupture fits):
    "spread" moves them so Q(s, a) gets exactly its target (w_c / sum w^2, not a
    non-expansion); "convex" moves each corner towards the target by its interpolation
    weight (Q stays within the values written); "counts" moves each corner by
    w_c / c_c of the error, where c_c, the corner's visit weight, sums the weights of the
    updates it has taken (1 at its own point), so a prototype averages what it was asked
    to be (docs/decisions.md D52); "average" moves each corner towards the target itself by
    w_c / c_c (each prototype is the weighted mean of the targets asked of it, Gordon
    1995's averager; D69)."""
    small_updates: str = setting("adjust", Options(("skip", "adjust")), INT)
    """An update with |delta| <= b_th: "adjust" (the default) moves Q(s, a) to its target
    through the owning leaf's corners by the ``fallback`` rule, without rupturing (unless
    the leaf spans several categories of a categorical dimension at (s, a): then it
    ruptures); "skip" changes nothing (thesis 3.7 step 2)."""
    criterion: str = setting("value", Options(("value", "policy")), INT)
    """What a merge within m_th costs: "value", the largest change of Q at a prototype it
    loses; "policy", that change only where it reaches max_a Q at the prototype's state
    (all Q-learning reads)."""
    gain_criterion: str = setting("value", Options(("value", "policy")), INT)
    """What an update gains, held against b_th and a make-room merge's cost: "value", its
    |delta|; "policy", |delta| only where the update can reach max_a Q at its state (its
    point is within |delta| of that max, before or after), else nothing."""
    room_criterion: str = setting("value", Options(("value", "policy")), INT)
    """What a make-room merge (``make_room="global"``) costs: "value", the largest change of
    Q at a prototype it loses; "policy", only the part of that change that reaches max_a Q
    at the prototype's state (so memory is taken first where the greedy policy is not
    decided)."""
    policy_margin: float = setting(0.0, Interval(float, 0), FLOAT)
    """With a "policy" criterion, a change counts as reaching its state's max when it comes
    within this margin of it (in the units of b_th and m_th: a fraction of the range of
    values written, or absolute), since that max may itself fall later."""
    guard_max: bool = setting(False, Options((False, True)), INT)
    """With the "counts" and "average" rules: an update at another point of a leaf may raise
    a corner up to the max over actions at the corner's state (as it was before the update),
    never past it, so only a sample at a prototype's own point can make it its state's
    greedy action, the one backups and the greedy policy read (docs/decisions.md D69)."""
    guard_states: bool = setting(False, Options((False, True)), INT)
    """With rupture="point": storing Q(x) exactly moves Q over the leaves around x. Before it
    does, each state of x's leaf along each state dimension is checked at x's actions (where
    that change is largest): when it would lift Q there above the max over actions at that
    state, or lower the point that is that max, the leaf is first cut at the state next to
    x's, so the change stays within one grid step of x's state and moves no other state's
    greedy action (docs/decisions.md D69)."""
    rupture: str = setting("bisect", Options(("point", "halve", "bisect", "placed")), INT)
    """Where a leaf ruptures: "point", a full cross at (s, a) (thesis 3.7); "halve"
    (docs/decisions.md D38), a full cross at the leaf's middle in the dimensions where
    (s, a) is inside; "bisect" (the default, D39), one cut at the middle of the dimension
    where the leaf is widest as a fraction of the domain. After "halve" or "bisect" Q(s, a)
    moves to its target in the smaller leaf (exactly at a corner, otherwise by the fallback
    rule). Categorical dimensions (the worm's gait codes) are cut at (s, a) itself. "placed":
    one cut at the (dimension, position) where the leaf's statistics say the cut removes the
    most squared error (``stat_*``), when it removes at least ``placed_fraction`` of it;
    otherwise as "bisect" (docs/decisions.md D69)."""
    rupture_evidence: int = setting(1, Interval(int, 1), INT)
    """A leaf ruptures on the rupture_evidence-th update with |delta| > b_th it receives
    since it was made or merged; the ones before move the leaf's corners towards the target
    by the non-expansive convex rule, so one sample's error neither splits a leaf nor
    overshoots across it. 1 (the default) is the thesis's rule: rupture on the first. The
    seller's settings file sets 2 and the pendulum's and gym's 3, each with
    merging_threshold 0.01 (fewer prototypes, faster balancing); both cost the worm, which
    keeps 1 (docs/decisions.md D40, D52)."""
    trigger: str = setting("errors", Options(("errors", "statistics")), INT)
    """When a leaf ruptures: "errors", on its ``rupture_evidence``-th update above b_th;
    "statistics", when its statistics show a cut that removes at least ``placed_fraction``
    of the squared error, a mean squared error above b_th**2, and (after each
    ``grace_period`` samples) a best dimension reliably better than the others (a Hoeffding
    bound at ``split_confidence``, or ``tie_threshold``)."""
    stat_leaves: int = setting(32, Interval(int, 0), INT)
    """How many leaves keep statistics at once (the active pool; the least recently
    updated gives its slot up). Used by rupture="placed" and trigger="statistics"."""
    stat_bins: int = setting(8, Interval(int, 2), INT)
    """Candidate cut positions per dimension of a leaf with statistics: every grid position
    where the leaf is at most this many steps wide, this many equal bins where it is wider."""
    grace_period: int = setting(10, Interval(int, 1), INT)
    """Samples a leaf's statistics hold before a cut is placed by them (and between two
    checks of trigger="statistics")."""
    split_confidence: float = setting(0.05, Interval(float, 0, 1, closed="neither"), FLOAT)
    """delta of the Hoeffding bound trigger="statistics" compares the best dimension's cut
    with the others' with."""
    tie_threshold: float = setting(0.05, Interval(float, 0), FLOAT)
    """tau: trigger="statistics" cuts when the Hoeffding bound is below it, whichever
    dimension is best."""
    placed_fraction: float = setting(0.3, Interval(float, 0, 1), FLOAT)
    """The fraction of a leaf's squared error (about the mean) a cut placed by statistics
    must remove."""

    constraints: ClassVar[dict[str, Constraint]] = {}  # from the declarations, below

    def __post_init__(self) -> None:
        check(self)  # the domain-dependent bound (capacity >= 2**d): PrototypeTree's

    def unread(self) -> dict[str, str]:
        """The settings these leave unread, each with what reads it (``mpq run`` refuses a
        change to one of them from its preset)."""
        out: dict[str, str] = {}

        def needs(keys: tuple[str, ...], what: str, now: str) -> None:
            for key in keys:
                out[f"approx.{key}"] = f"read only with approx.{what} (this run: {now})"

        if self.schedule != "rising":
            needs(("schedule_gain",), "schedule=rising", self.schedule)
        if self.make_room != "global":
            needs(("room_criterion",), "make_room=global", self.make_room)
        policy = {"criterion": self.criterion, "gain_criterion": self.gain_criterion}
        if self.make_room == "global":
            policy["room_criterion"] = self.room_criterion
        if "policy" not in policy.values():
            needs(("policy_margin",), "criterion, gain_criterion or room_criterion=policy",
                  ", ".join(f"{k}={v}" for k, v in policy.items()))
        if self.fallback not in ("counts", "average"):
            needs(("guard_max",), "fallback=counts or average", f"fallback={self.fallback}")
        if self.rupture != "point":
            needs(("guard_states",), "rupture=point", f"rupture={self.rupture}")
        if self.rupture != "placed" and self.trigger != "statistics":
            needs(("stat_leaves", "stat_bins", "grace_period", "placed_fraction"),
                  "rupture=placed or trigger=statistics",
                  f"rupture={self.rupture}, trigger={self.trigger}")
        if self.trigger != "statistics":
            needs(("split_confidence", "tie_threshold"), "trigger=statistics",
                  f"trigger={self.trigger}")
        return out


MovingConfig.constraints = declared(MovingConfig)


@dataclass(frozen=True)
class KernelLayout:
    """Where the kernels find each setting they read: its slot in the int64 ``settings``
    array (after the ``fixed`` slots the domain fills) or in the float64 ``fp`` array (whose
    head the float settings take), and the code of each of an option's values."""

    fixed: tuple[str, ...]
    """Slots of ``settings`` that come from the domain, not from a setting, in order."""
    ints: tuple[str, ...]
    """The settings in ``settings`` after the fixed slots, in declaration order."""
    floats: tuple[str, ...]
    """The settings at the head of ``fp``, in declaration order."""
    options: dict[str, tuple[Any, ...]]
    """Each option setting's values; a value's code is its index."""

    def slot(self, name: str) -> int:
        """The index of ``name`` (a fixed slot or an int setting) in ``settings``, or of a
        float setting in ``fp``."""
        if name in self.floats:
            return self.floats.index(name)
        if name in self.fixed:
            return self.fixed.index(name)
        return len(self.fixed) + self.ints.index(name)  # ValueError names an unknown one

    def code(self, name: str, value: Any) -> int:
        """The code the kernels compare ``name``'s slot with for ``value``."""
        return self.options[name].index(value)

    @property
    def n_ints(self) -> int:
        """The length of the ``settings`` array."""
        return len(self.fixed) + len(self.ints)


def _layout(cls: type) -> KernelLayout:
    ints, floats, options = [], [], {}
    for f in fields(cls):
        kernel = f.metadata.get("kernel")
        allows = f.metadata.get("allows")
        if isinstance(allows, Options):
            options[f.name] = allows.values
        if kernel == INT:
            ints.append(f.name)
        elif kernel == FLOAT:
            floats.append(f.name)
    return KernelLayout(("n_state", "categorical"), tuple(ints), tuple(floats), options)


KERNEL = _layout(MovingConfig)
"""The kernels' view of :class:`MovingConfig`."""


def kernel_value(config: MovingConfig, name: str) -> int | float:
    """``config``'s setting ``name`` as the kernels store it: an option's code, a bool as 0 or
    1, an int or a float as it is."""
    value = getattr(config, name)
    if name in KERNEL.options:
        return KERNEL.code(name, value)
    if name in KERNEL.floats:
        return float(value)
    return int(value)
