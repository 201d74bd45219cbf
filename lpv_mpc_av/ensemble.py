"""Plant ensembles for robust tuning (``lpv-mpc tune --plants SPEC``): parsing, sampling, validation.

An ensemble is a list of :class:`~av_foundation.params.PlantConfig`, each a plant the controller
does not know (its own model stays the configured one). SPEC is either a YAML file or a compact
string of groups separated by ``;``::

    linear;cr-st:1,2;linear:mass=0.8..1.2,cornering=0.8..1.2,servo_tau=0..0.1,delay=0..0.1;samples=4;seed=1

- a **group** ``MODEL[:ITEM,ITEM,...]`` starts from ``--plant MODEL``'s shipped defaults
  (``config/plants/MODEL.yaml``: e.g. the CommonRoad models' 0.05 s servo). ITEMs are parameter
  sets (CommonRoad ``1`` ``2`` ``3`` / ``ford_escort`` ``bmw_320i`` ``vw_vanagon``, Pacejka
  surfaces ``dry`` ``wet`` ``snow`` ``ice``): one member per set; ``KEY=VALUE``: a fixed value;
  ``KEY=LO..HI``: a range, sampled; ``samples=N``: this group's sample count;
- **options** ``samples=N`` (default 4: samples per group with ranges, per set) and ``seed=N``
  (default 0) as groups of their own.

A group without ranges gives one member per set (one if no set is named); a group with ranges
gives ``samples`` members per set, drawn by Latin hypercube sampling (each range cut into
``samples`` equal strata, one point per stratum, strata paired at random; the ranges in the order
of their PlantConfig names, whatever the order written) from
``numpy.random.Generator(PCG64([seed, group index]))`` and rounded to 4 decimals: the same SPEC
gives the same members on every run (and they are listed in the run's fingerprint).

KEYs (a value or a range): ``mass``, ``inertia``, ``cornering`` (scale factors of the plant's mass,
yaw inertia, cornering stiffness: PlantConfig ``mass_scale``, ``inertia_scale``,
``cornering_scale``), ``friction`` (pacejka: the peak coefficient; cr-std and cr-mb: a factor on
the set's tyre friction; refused for linear and cr-st, whose tyres are linear), ``servo_tau``
(alias ``servo``), ``servo_rate``, ``delay`` [s], and any other PlantConfig field as a fixed value
(``substeps``, ``pacejka_c``, ...). How each maps per model: :mod:`av_plant_sim.plants`.

The YAML form has the same content::

    samples: 4
    seed: 1
    plants:
      - linear                     # a group as a string, as in the compact form
      - {model: cr-st, sets: [1, 2]}
      - {model: linear, mass: [0.8, 1.2], cornering: [0.8, 1.2], servo_tau: [0, 0.1], delay: [0, 0.1]}
"""
from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np

from av_foundation.params import (COMMONROAD_MODELS, COMMONROAD_SET_NAMES, PACEJKA_SURFACES, PLANT_KEYS, PLANT_MODELS,
                               PLANT_RANGES, ParameterError, _read_yaml, plant_config)

__all__ = ["Ensemble", "parse_ensemble", "latin_hypercube", "ALIASES", "DEFAULT_SAMPLES"]

DEFAULT_SAMPLES = 4
MAX_MEMBERS = 1000
ALIASES = {"mass": "mass_scale", "inertia": "inertia_scale", "cornering": "cornering_scale", "servo": "servo_tau"}
_NOT_KEYS = {"model", "vehicle_set"}  # given as the group's model and sets
_INT_KEYS = {"substeps"}
DECIMALS = 4


@dataclasses.dataclass(frozen=True)
class Ensemble:
    spec: str                       # as given
    members: tuple                  # PlantConfig per member
    samples: int
    seed: int

    def describe(self) -> list:
        """JSON-ready list of the members (for fingerprints and outputs)."""
        return [dataclasses.asdict(m) for m in self.members]

    def labels(self) -> list:
        return [m.label() for m in self.members]


def latin_hypercube(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, d)`` points in [0, 1)^d, one in each of the ``n`` strata of every coordinate."""
    out = np.empty((n, d))
    for k in range(d):
        out[:, k] = (rng.permutation(n) + rng.random(n)) / n
    return out


def _number(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ParameterError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ParameterError(f"{what}: {text!r} is not a finite number")
    return v


def _key(name: str, where: str) -> str:
    key = ALIASES.get(name, name)
    if key in _NOT_KEYS:
        raise ParameterError(f"{where}: give the model as the group's name and sets as items (1, 2, 3, bmw_320i, ...), "
                             f"not {name}=")
    if key not in PLANT_KEYS:
        known = sorted(set(ALIASES) | (PLANT_KEYS - _NOT_KEYS))
        raise ParameterError(f"{where}: unknown key {name!r} (known: {', '.join(known)})")
    return key


def _value(key: str, raw, where: str):
    """A fixed value (float or int) or a (lo, hi) range of a key, validated against PLANT_RANGES."""
    lo_hi = None
    if isinstance(raw, (list, tuple)):
        if len(raw) != 2:
            raise ParameterError(f"{where}: a range is [low, high], got {raw!r}")
        lo_hi = tuple(_number(str(v), f"{where} {key}") for v in raw)
    elif isinstance(raw, str) and ".." in raw:
        parts = raw.split("..")
        if len(parts) != 2:
            raise ParameterError(f"{where}: a range is LOW..HIGH, got {key}={raw}")
        lo_hi = tuple(_number(v.strip(), f"{where} {key}") for v in parts)
    if lo_hi is None:
        if isinstance(raw, bool):
            raise ParameterError(f"{where}: {key} must be a number, got {raw!r}")
        v = _number(str(raw), f"{where} {key}")
        _in_range(key, v, where)
        if key in _INT_KEYS:
            if int(v) != v:
                raise ParameterError(f"{where}: {key} must be an integer, got {raw!r}")
            return int(v)
        return v
    lo, hi = lo_hi
    if key in _INT_KEYS:
        raise ParameterError(f"{where}: {key} takes a fixed value, not a range")
    if not lo <= hi:
        raise ParameterError(f"{where}: range {key}={lo:g}..{hi:g} has low > high")
    _in_range(key, lo, where)
    _in_range(key, hi, where)
    return (lo, hi) if lo < hi else lo


def _in_range(key: str, v: float, where: str) -> None:
    lo, hi, desc = PLANT_RANGES[key]
    if not lo <= v <= hi:
        raise ParameterError(f"{where}: {key} = {v:g} is outside [{lo:g}, {hi:g}] ({desc})")


def _count(text, what: str, low: int) -> int:
    try:
        v = int(str(text).strip())
    except ValueError:
        raise ParameterError(f"{what} must be an integer, got {text!r}") from None
    if v < low:
        raise ParameterError(f"{what} must be >= {low}, got {v}")
    return v


def _set_item(model: str, item: str, where: str) -> str:
    key = item.strip().lower().replace(" ", "_").replace("-", "_")
    if model in COMMONROAD_MODELS and (key in ("1", "2", "3") or key in COMMONROAD_SET_NAMES):
        return key
    if model == "pacejka" and key in PACEJKA_SURFACES:
        return key
    if model in COMMONROAD_MODELS:
        raise ParameterError(f"{where}: {item!r} is not a CommonRoad parameter set (1, 2, 3, "
                             f"{', '.join(COMMONROAD_SET_NAMES)}) or KEY=VALUE")
    if model == "pacejka":
        raise ParameterError(f"{where}: {item!r} is not a Pacejka surface ({', '.join(PACEJKA_SURFACES)}) or KEY=VALUE")
    raise ParameterError(f"{where}: {item!r}: the {model} plant has no parameter sets; items are KEY=VALUE "
                         f"or KEY=LOW..HIGH")


def _group(model: str, sets: list, values: dict, samples: int | None, where: str) -> dict:
    if model not in PLANT_MODELS:
        raise ParameterError(f"{where}: unknown plant model {model!r} (one of {', '.join(PLANT_MODELS)})")
    sets = [_set_item(model, str(s), where) for s in sets]
    vals = {}
    for name, raw in values.items():
        key = _key(str(name), where)
        if key in vals:
            raise ParameterError(f"{where}: {name} given twice")
        vals[key] = _value(key, raw, where)
    return {"model": model, "sets": sets or [None], "values": vals, "samples": samples, "where": where}


def _parse_compact(spec: str):
    groups, opts = [], {}
    for gi, text in enumerate(t.strip() for t in spec.split(";")):
        if not text:
            continue
        where = f"--plants group {gi + 1} ({text!r})"
        head, _, rest = text.partition(":")
        head = head.strip()
        if "=" in head and not rest:
            name, _, v = head.partition("=")
            name = name.strip()
            if name not in ("samples", "seed"):
                raise ParameterError(f"{where}: an option is samples=N or seed=N; a group is MODEL[:ITEMS] "
                                     f"(models: {', '.join(PLANT_MODELS)})")
            if name in opts:
                raise ParameterError(f"{where}: {name} given twice")
            opts[name] = _count(v, f"--plants {name}", 1 if name == "samples" else 0)
            continue
        sets, values, samples = [], {}, None
        for item in (i.strip() for i in rest.split(",")) if rest.strip() else ():
            if not item:
                raise ParameterError(f"{where}: empty item")
            if "=" in item:
                k, _, v = item.partition("=")
                k, v = k.strip(), v.strip()
                if k == "samples":
                    samples = _count(v, f"{where} samples", 1)
                elif k in values:
                    raise ParameterError(f"{where}: {k} given twice")
                else:
                    values[k] = v
            else:
                sets.append(item)
        groups.append(_group(head, sets, values, samples, where))
    return groups, opts


def _parse_yaml(path: pathlib.Path):
    data = _read_yaml(path, "plant ensemble file")
    if not isinstance(data, dict) or "plants" not in data:
        raise ParameterError(f"{path}: expected a mapping with a 'plants' list (and optional samples, seed)")
    unknown = sorted(set(map(str, data)) - {"plants", "samples", "seed"})
    if unknown:
        raise ParameterError(f"{path}: unknown key(s) {', '.join(unknown)} (known: plants, samples, seed)")
    opts = {}
    for name in ("samples", "seed"):
        if name in data:
            if isinstance(data[name], bool):
                raise ParameterError(f"{path}: {name} must be an integer, got {data[name]!r}")
            opts[name] = _count(data[name], f"{path}: {name}", 1 if name == "samples" else 0)
    plants = data["plants"]
    if not isinstance(plants, list) or not plants:
        raise ParameterError(f"{path}: 'plants' must be a non-empty list")
    groups = []
    for gi, entry in enumerate(plants):
        where = f"{path}: plants[{gi}]"
        if isinstance(entry, str):
            g, o = _parse_compact(entry)
            if o or len(g) != 1:
                raise ParameterError(f"{where}: a string entry is one group MODEL[:ITEMS], got {entry!r}")
            g[0]["where"] = where
            groups += g
            continue
        if not isinstance(entry, dict) or "model" not in entry:
            raise ParameterError(f"{where}: expected a mapping with 'model' (or a string MODEL[:ITEMS])")
        entry = dict(entry)
        model = str(entry.pop("model"))
        sets = []
        for name in ("set", "sets"):
            if name in entry:
                v = entry.pop(name)
                sets += [str(s) for s in (v if isinstance(v, list) else [v])]
        samples = _count(entry.pop("samples"), f"{where} samples", 1) if "samples" in entry else None
        groups.append(_group(model, sets, entry, samples, where))
    return groups, opts


def parse_ensemble(spec: str) -> Ensemble:
    """The ensemble of ``--plants SPEC`` (a YAML file or the compact form; see the module docstring)."""
    if not isinstance(spec, str) or not spec.strip():
        raise ParameterError("--plants needs a SPEC: a YAML file or groups such as 'linear;cr-st:1,2'")
    spec = spec.strip()
    path = pathlib.Path(spec)
    if spec.endswith((".yaml", ".yml")) or (path.is_file() and ";" not in spec and ":" not in spec):
        if not path.is_file():
            raise ParameterError(f"--plants {spec}: no such file")
        groups, opts = _parse_yaml(path)
    else:
        groups, opts = _parse_compact(spec)
    if not groups:
        raise ParameterError(f"--plants {spec!r}: no plant group")
    samples = opts.get("samples", DEFAULT_SAMPLES)
    seed = opts.get("seed", 0)
    members = []
    for gi, g in enumerate(groups):
        fixed = {k: v for k, v in g["values"].items() if not isinstance(v, tuple)}
        ranges = {k: g["values"][k] for k in sorted(g["values"]) if isinstance(g["values"][k], tuple)}
        n = g["samples"] or samples
        if ranges:
            u = latin_hypercube(n, len(ranges), np.random.Generator(np.random.PCG64([seed, gi])))
            points = [{k: round(lo + (hi - lo) * u[i, c], DECIMALS) for c, (k, (lo, hi)) in enumerate(ranges.items())}
                      for i in range(n)]
        else:
            points = [{}]
        for s in g["sets"]:
            try:
                base = plant_config(g["model"], s)
            except ParameterError as exc:
                raise ParameterError(f"{g['where']}: {exc}") from None
            for pt in points:
                try:
                    members.append(base.replace(**fixed, **pt))
                except (ParameterError, TypeError) as exc:
                    raise ParameterError(f"{g['where']}: {exc}") from None
                if len(members) > MAX_MEMBERS:
                    raise ParameterError(f"--plants: more than {MAX_MEMBERS} members")
    return Ensemble(spec=spec, members=tuple(members), samples=samples, seed=seed)
