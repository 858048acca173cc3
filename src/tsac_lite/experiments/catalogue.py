"""The built-in studies (``python -m tsac_lite study NAME``) and the named settings and method sets they are made of,
read from ``catalogue.json`` (shipped in this package); :func:`load_study` finds a study by name or reads one from a
JSON file.

``catalogue.json`` has three sections; every entry says what it is in its ``about`` (a study in its ``description``,
the :class:`~tsac_lite.experiments.study.Study` field that study.json keeps):

- ``blocks``: named config overrides (``{"overrides": {...}}``, dotted paths as in ``Study.overrides``): benchmark
  settings (:data:`MTRL_BENCHMARK`, :data:`CPU_SCALE`, ...) and single methods (:data:`DIAGNOSIS_TSAC`, ...);
- ``method_sets``: method label -> that method's overrides, each set in one of three forms:
  ``{"methods": {label: overrides}}``; ``{"from": SET, "only": [label, ...]}`` (those methods of another set, in
  that order); ``{"base": overrides, "vary": FIELD, "values": [...]}`` (one method per value, labelled by it);
- ``studies``: name -> the fields of a :class:`~tsac_lite.experiments.study.Study`, where ``methods`` names a method
  set or is one, or is a list of these joined in order (a label may appear once).

Wherever overrides are given they are a dict, the name of a block, or a list of these merged in order: a later value
wins and a key keeps the place where it first appears, as in ``{**a, **b}``.
"""

from __future__ import annotations

import copy
import json
from importlib import resources
from pathlib import Path
from typing import Any

from tsac_lite.experiments.study import Study
from tsac_lite.run.config import ConfigError
from tsac_lite.run.files import load_json, quoted

CATALOGUE = json.loads((resources.files(__package__) / "catalogue.json").read_text())
"""``catalogue.json`` as read."""


def _overrides(spec: str | dict | list, where: str = "top level") -> dict[str, Any]:
    """The overrides ``spec`` stands for: a dict, a block name, or a list of these merged in order."""
    if isinstance(spec, str):
        if spec not in CATALOGUE["blocks"]:
            raise KeyError(f"catalogue.json, {where}: no block {spec!r}; blocks are {sorted(CATALOGUE['blocks'])}")
        return _overrides(CATALOGUE["blocks"][spec]["overrides"], f"block {spec}")
    if isinstance(spec, list):
        merged: dict[str, Any] = {}
        for layer in spec:
            merged.update(_overrides(layer, where))
        return merged
    return copy.deepcopy(spec)


def _methods(spec: str | dict | list, where: str = "top level") -> dict[str, dict[str, Any]]:
    """The method set ``spec`` stands for (its name, the set itself, or a list of these joined): label -> overrides."""
    if isinstance(spec, list):
        joined: dict[str, dict[str, Any]] = {}
        for part in spec:
            methods = _methods(part, where)
            repeated = sorted(set(methods) & set(joined))
            if repeated:
                raise ValueError(f"catalogue.json, {where}: method label(s) {repeated} given twice")
            joined.update(methods)
        return joined
    if isinstance(spec, str):
        if spec not in CATALOGUE["method_sets"]:
            raise KeyError(f"catalogue.json, {where}: no method set {spec!r}; method sets are "
                           f"{sorted(CATALOGUE['method_sets'])}")
        return _methods(CATALOGUE["method_sets"][spec], f"method set {spec}")
    forms = {"methods", "from", "vary"} & set(spec)
    if len(forms) != 1:
        raise ValueError(f"catalogue.json, {where}: a method set has exactly one of 'methods', 'from' and 'vary'")
    if "methods" in spec:
        return {label: _overrides(o, f"{where}, method {label}") for label, o in spec["methods"].items()}
    if "from" in spec:
        source = _methods(spec["from"], where)
        return {label: source[label] for label in spec["only"]}
    base = _overrides(spec.get("base", {}), where)
    return {str(value): {**copy.deepcopy(base), spec["vary"]: value} for value in spec["values"]}


def _study(name: str, entry: dict[str, Any]) -> Study:
    fields = {k: v for k, v in entry.items() if k not in ("methods", "overrides")}
    return Study.from_dict({"name": name, "methods": _methods(entry["methods"], f"study {name}"),
                            "overrides": _overrides(entry.get("overrides", {}), f"study {name}"), **fields})


ABOUT: dict[str, str] = {name: entry["about"] for section in ("blocks", "method_sets")
                         for name, entry in CATALOGUE[section].items()}
"""Block or method set name -> what it is."""

MTRL_BENCHMARK = _overrides("MTRL_BENCHMARK")
DIAGNOSIS_BENCHMARK = _overrides("DIAGNOSIS_BENCHMARK")
CPU_SCALE = _overrides("CPU_SCALE")
MTSAC_ONE_HOT = _overrides("MTSAC_ONE_HOT")
DIAGNOSIS_TSAC = _overrides("DIAGNOSIS_TSAC")
PAPER_METHODS = _methods("PAPER_METHODS")
TABLE1_METHODS = _methods("TABLE1_METHODS")
DIAGNOSIS_METHODS = _methods("DIAGNOSIS_METHODS")
DIAGNOSIS_MT10_METHODS = tuple(_methods("DIAGNOSIS_MT10_METHODS"))
"""The labels of the MT10 diagnosis' methods (of :data:`DIAGNOSIS_METHODS`)."""
EDITING_METHODS = _methods("EDITING_METHODS")
# What each of these is: ABOUT[name], the entry's "about" in catalogue.json.

STUDIES: dict[str, Study] = {name: _study(name, entry) for name, entry in CATALOGUE["studies"].items()}
"""Built-in studies by name: ``python -m tsac_lite study NAME``."""


def load_study(spec: str | Path) -> Study:
    """A study by name (one of :data:`STUDIES`) or from a JSON file."""
    if str(spec) in STUDIES:
        return STUDIES[str(spec)]
    path = Path(spec)
    if not path.exists():
        raise ConfigError(f"study {str(spec)!r} is neither a built-in study {sorted(STUDIES)} nor a JSON file")
    try:
        data = load_json(path)
    except ValueError as err:
        raise ConfigError(f"{path} is not valid JSON: {quoted(str(err), 200, raw=True)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path} holds a {type(data).__name__}, not a study (a JSON object)")
    try:
        return Study.from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
