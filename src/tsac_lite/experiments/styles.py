"""One name and one colour per method, for every figure of the package and its notebooks.

A method is named by what it trains: the algorithm (``TrainConfig.algo``) and, for MT-SAC and PCGrad, whether the
networks read the one-hot task id (``one_hot_input``). The tables (:mod:`tsac_lite.experiments.tables`) label runs
by :attr:`study_curves.Curves.label`, the paper's names for the paper's methods ("TSAC" is TSAC on CARE, the paper's
configuration); figures name them by :func:`name`, which tells the two TSACs apart, and colour them by
:func:`colour`. Other groups (a study's variants: editing functions, diagnosis variants) keep their own names and
get a colour of their own here where they have one, or matplotlib's next colour otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib.colors as mcolors


@dataclass(frozen=True)
class Style:
    name: str
    """How figures name the method."""
    colour: str
    """Its colour in every figure."""
    labels: tuple[str, ...] = ()
    """Other names the method goes by (``Curves.label``, ``registry.ALGORITHMS[algo].label``, a study's method
    name), all drawn as this one."""


METHODS: dict[tuple[str, bool], Style] = {
    ("tsac-care", True): Style("TSAC on CARE", "#d62728", ("TSAC", "tsac-care")),
    ("tsac", True): Style("TSAC (MT-SAC trunk)", "#ff7f0e"),
    ("care", True): Style("CARE", "#2ca02c", ("care",)),
    ("mtsac", False): Style("MT-SAC, no task id, as in mtrl", "#1f77b4", ("MT-SAC, no task id",)),
    ("mtsac", True): Style("MT-SAC with one-hot task id", "#9467bd", ("mtsac-one-hot",)),
    ("softmod", True): Style("Soft-Mod", "#8c564b", ("Soft Modularization", "softmod")),
    ("pcgrad", True): Style("PCGrad", "#e377c2", ("pcgrad",)),
}
"""(algo, one_hot_input) -> the method's style. Algorithms that always read the task id are keyed with True."""

VARIANTS: dict[str, str] = {
    "sp_dominated": "#d62728", "acp_dominated": "#17becf", "equal": "#7f7f7f", "softclip": "#bcbd22",
    "acp-alpha-0.05": "#ff7f0e",
}
"""Colours of named variants that are not methods: the editing functions of Eq. 10 and the ablation, and the MT10
diagnosis' default TSAC. The paper's choice, ``sp_dominated``, takes the colour of TSAC on CARE: the paper's TSAC,
whose Table I runs are the ``sp_dominated`` curves of Fig. 6 at CPU scale."""

PAPER = "paper"
"""The legend's word for the paper's cells (drawn dotted, in their method's colour)."""

_BY_LABEL = {alias: style for style in METHODS.values() for alias in (style.name, *style.labels)}
# The bare "MT-SAC" of registry.ALGORITHMS (a run of algo "mtsac" at the package's default, one_hot_input = True)
# and the paper's "MT-SAC" (mtrl's, without the id) differ: "MT-SAC" alone is read as the run's label, the one-hot.
_BY_LABEL["MT-SAC"] = METHODS["mtsac", True]


def method_style(algo: str, one_hot_input: bool = True) -> Style:
    """The style of a run of ``algo`` (one_hot_input as its config has it); a KeyError for an unknown algo."""
    key = (algo, one_hot_input if (algo, False) in METHODS else True)
    return METHODS[key]


def style(label: str) -> Style | None:
    """The style of a method given by any of its names (``Curves.label``, a figure name, a registry label, a
    study's method name), or None for a name that is no method of the table."""
    return _BY_LABEL.get(label)


def name(label: str) -> str:
    """A figure's name for ``label``: the method's name in :data:`METHODS`, or ``label`` itself."""
    found = style(label)
    return found.name if found else label


def colour(label: str) -> str | None:
    """The colour of ``label`` (a method, or a variant of :data:`VARIANTS`); None where there is none, so that
    matplotlib picks its next colour."""
    found = style(label)
    if found:
        return found.colour
    return VARIANTS.get(label)


def curves_style(curves) -> Style | None:
    """The style of a :class:`study_curves.Curves` group: by its label (which names a paper method's runs by the
    algorithm and task id they trained), or None for a variant."""
    return style(curves.label)


def curves_name(curves) -> str:
    """The figure name of a :class:`study_curves.Curves` group (:func:`curves_style`), or its own label."""
    found = curves_style(curves)
    return found.name if found else curves.label


def curves_colour(curves) -> str | None:
    """The colour of a :class:`study_curves.Curves` group: its method's, or its variant's (:data:`VARIANTS`)."""
    return colour(curves.label)


def muted(colour_: str | None, amount: float = 0.55) -> str | None:
    """``colour_`` mixed with white by ``amount`` (0: itself, 1: white), for committed references drawn behind a
    short run of the same method; None stays None."""
    if colour_ is None:
        return None
    r, g, b = mcolors.to_rgb(colour_)
    return mcolors.to_hex((r + (1 - r) * amount, g + (1 - g) * amount, b + (1 - b) * amount))


SEED_MARKERS = ("o", "s", "^", "v", "D", "P")
"""Markers that tell seeds apart where each seed is a line of its own: seed k takes the (k-1)-th."""


def seed_marker(seed: int) -> str:
    return SEED_MARKERS[(seed - 1) % len(SEED_MARKERS)]


def legend_table() -> list[dict]:
    """The table as rows (name, algo, task id, colour), for a notebook to print."""
    return [{"name": s.name, "algo": algo, "task_id": "one-hot" if one_hot else "none", "colour": s.colour}
            for (algo, one_hot), s in METHODS.items()]
