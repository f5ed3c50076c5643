"""The campaign spec of ``hydro-campaign``: which parameters to spread, how, and the draws.

A spec is a YAML mapping::

    controllers: [mrbfnn_rise, feedback_linearization]
    duration: 20.0             # simulated seconds per run
    samples: 200               # random draws; or `grid: true` for the product of every `values` list
    seed: 7
    set:                       # optional: values every draw takes (not spread, not in runs.csv)
      controller.valve_states.use: true
    parameters:                # <node>.<parameter as in the params file>; node: plant, controller, common
      plant.payload.mass: {uniform: [5.0, 20.0]}
      plant.hydraulics.bulk_modulus: {normal: [600.0e+6, 60.0e+6]}
      plant.friction.coulomb: {log_uniform: [10.0, 200.0], joints: [1, 2]}
      plant.actuation.delay: {values: [0.0, 0.001, 0.002]}
      controller.timing.actuation_delay: {values: [1.0], of: plant.actuation.delay}
      plant.valve.time_constant: {uniform: [0.0, 0.010]}
      controller.valve.time_constant: {uniform: [0.7, 1.3], of: plant.valve.time_constant}

``common`` is the ``/**`` section every node reads. A per-joint parameter gets one independent draw
per entry; ``joints:`` (numbers from 1, in ``joint_names`` order) limits the spread to those
entries, the others keep the params file's value. ``of: <key>`` makes the drawn value a factor of
an earlier parameter's value in the same draw, entry by entry or of a scalar (the controller's nominal estimate of
a plant's value, 30 % off either way, above); ``runs.csv`` lists the factor. Every parameter is
checked against the
:class:`~hydro_common.params.ParamSpec` of the node that reads it: unknown names, bad
distributions and values outside the parameter's range are :class:`ConfigError` naming the key.
Draws are made once, up front, from ``numpy.random.default_rng(seed)`` in spec order, so a seed
gives the same runs whatever executes them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hydro_common.errors import ConfigError
from hydro_common.params import PER_JOINT, ParamSpec, check_value
from hydro_common.params_file import WILDCARD, load_yaml, node_params
from hydro_controller.params import CONTROLLER_TYPES, controller_specs
from hydro_model.common import joint_count
from hydro_plant.plant import plant_specs

#: Spec node names and the params-file section each one overrides.
NODES = {"plant": "plant", "controller": "controller", "common": WILDCARD}
#: Distribution name -> number of arguments.
DISTRIBUTIONS = {"uniform": 2, "normal": 2, "log_uniform": 2, "values": None}
TOP_KEYS = ("controllers", "duration", "samples", "grid", "seed", "set", "parameters")


@dataclass(frozen=True)
class Parameter:
    """One spread parameter: ``node.name`` with its distribution over the ``entries`` it varies.

    ``entries`` are 0-based indices into a per-joint array, or ``(None,)`` for a scalar.
    """

    key: str  # as written in the spec, e.g. plant.friction.coulomb
    node: str  # plant, controller or common
    name: str  # the params-file name, e.g. friction.coulomb
    spec: ParamSpec
    distribution: str
    args: tuple[Any, ...]
    entries: tuple[int | None, ...]
    of: str | None = None  # the key of the earlier parameter whose value the drawn one multiplies

    def columns(self, joint_names: list[str]) -> list[str]:
        """Column names in ``runs.csv``: the key, with ``.<joint name>`` per entry of an array."""
        return [self.key if e is None else f"{self.key}.{joint_names[e]}" for e in self.entries]


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed spec plus the base params it applies to; :meth:`draws` gives the parameter values."""

    controllers: tuple[str, ...]
    duration: float
    samples: int
    grid: bool
    seed: int
    parameters: tuple[Parameter, ...]
    joint_names: tuple[str, ...]
    fixed: tuple[tuple[str, str, Any], ...] = ()  # (node, name, value) of ``set:``, every draw

    def columns(self) -> list[str]:
        """Every sampled parameter entry, in spec order (the parameter columns of ``runs.csv``)."""
        return [c for p in self.parameters for c in p.columns(list(self.joint_names))]

    def draws(self) -> list[dict[str, Any]]:
        """One ``{column: value}`` per draw (``samples`` random draws, or the grid's product)."""
        cols = self.columns()
        if self.grid:
            per_entry = [list(p.args) for p in self.parameters for _ in p.entries]
            return [dict(zip(cols, combo, strict=True)) for combo in itertools.product(*per_entry)]
        rng = np.random.default_rng(self.seed)
        table: list[list[Any]] = []
        for p in self.parameters:
            for _ in p.entries:
                table.append(_sample(rng, p.distribution, p.args, self.samples))
        return [{c: table[i][d] for i, c in enumerate(cols)} for d in range(self.samples)]

    def overrides(self, draw: dict[str, Any], sections: dict[str, dict[str, Any]]
                  ) -> dict[str, dict[str, Any]]:
        """The params-file overrides ``{section: {name: value}}`` of one draw on ``sections``."""
        out: dict[str, dict[str, Any]] = {}
        for node, name, fixed in self.fixed:
            out.setdefault(NODES[node], {})[name] = fixed
        for p in self.parameters:
            value: Any = self.values(p, draw)
            if p.entries != (None,):
                base = list(_base_value(p, sections))
                for e, v in zip(p.entries, value, strict=True):
                    if e is not None:  # always, for an array parameter
                        base[e] = v
                value = base
            out.setdefault(NODES[p.node], {})[p.name] = value
        return out

    def values(self, p: Parameter, draw: dict[str, Any]) -> Any:
        """The value one draw gives ``p``: a scalar, or a list over ``p.entries`` (the factor times
        the other parameter's value with ``of``)."""
        names = list(self.joint_names)
        drawn = [draw[c] for c in p.columns(names)]
        if p.of is not None:
            other = next(q for q in self.parameters if q.key == p.of)
            base = self.values(other, draw)
            drawn = [f * v for f, v in zip(drawn, base if isinstance(base, list) else [base] * len(drawn),
                                           strict=True)]
        return drawn[0] if p.entries == (None,) else drawn


def _sample(rng: np.random.Generator, distribution: str, args: tuple[Any, ...], count: int) -> list[Any]:
    if distribution == "uniform":
        return [float(v) for v in rng.uniform(args[0], args[1], count)]
    if distribution == "normal":
        return [float(v) for v in rng.normal(args[0], args[1], count)]
    if distribution == "log_uniform":
        return [float(v) for v in np.exp(rng.uniform(math.log(args[0]), math.log(args[1]), count))]
    return [args[int(i)] for i in rng.integers(0, len(args), count)]


def _base_value(p: Parameter, sections: dict[str, dict[str, Any]]) -> list[Any]:
    """The params file's value of an array parameter, as the node reading it sees it."""
    node = "plant" if p.node == "common" else p.node
    n = joint_count(node_params(sections, node))
    value = node_params(sections, node).get(p.name, p.spec.default)
    if not isinstance(value, (list, tuple, np.ndarray)):
        value = [value] * n
    return list(value)


def _specs_of(node: str) -> dict[str, ParamSpec]:
    if node == "plant":
        specs = plant_specs()
    elif node == "controller":
        specs = controller_specs()
    else:  # common: what every node reads from /**; a name either node knows is accepted
        specs = plant_specs() + controller_specs()
    return {s.name: s for s in specs}


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(key, f"expected a finite number, got {value!r}")
    return float(value)


def _check_in_range(key: str, spec: ParamSpec, value: Any) -> Any:
    """``value`` checked against the parameter's type and range (one entry of an array)."""
    scalar = ParamSpec(spec.name, spec.kind, spec.description, spec.unit, None, spec.low, spec.high,
                       spec.low_open, spec.high_open, spec.choices)
    return check_value(scalar, value, None, key)


def _parse_parameter(key: str, body: Any, joint_names: list[str], grid: bool, earlier: dict[str, Parameter]
                     ) -> Parameter:
    node, _, name = key.partition(".")
    if node not in NODES or not name:
        raise ConfigError(f"parameters.{key}", f"expected <node>.<parameter> with node one of {', '.join(NODES)}")
    specs = _specs_of(node)
    where = f"parameters.{key}"
    if name not in specs:
        raise ConfigError(where, f"unknown parameter {name!r} of {node}")
    spec = specs[name]
    if spec.name in ("joint_names",) or spec.length not in (None, PER_JOINT):
        raise ConfigError(where, "this parameter cannot be spread by a campaign")
    if not isinstance(body, dict):
        raise ConfigError(where, f"expected a mapping like {{uniform: [low, high]}}, got {body!r}")
    unknown = set(body) - set(DISTRIBUTIONS) - {"joints", "of"}
    if unknown:
        raise ConfigError(f"{where}.{sorted(unknown)[0]}",
                          f"unknown key; expected one of {', '.join(DISTRIBUTIONS)} and optionally joints, of")
    of = body.get("of")
    if of is not None:
        if not isinstance(of, str) or of not in earlier:
            raise ConfigError(f"{where}.of", f"expected the key of a parameter listed before this one, got {of!r}")
        if spec.kind is not float:
            raise ConfigError(f"{where}.of", f"{name} is not a float parameter: it cannot be a factor of another")
    dists = [d for d in DISTRIBUTIONS if d in body]
    if len(dists) != 1:
        raise ConfigError(where, f"give exactly one distribution of {', '.join(DISTRIBUTIONS)}")
    dist = dists[0]
    dwhere = f"{where}.{dist}"
    args = body[dist]
    if not isinstance(args, list) or not args:
        raise ConfigError(dwhere, f"expected a non-empty list, got {args!r}")
    if grid and dist != "values":
        raise ConfigError(dwhere, "grid: true takes only `values` lists")
    if dist == "values" and of is not None:  # factors: the product is checked with the draws
        checked = tuple(_number(f"{dwhere}[{i}]", v) for i, v in enumerate(args))
    elif dist == "values":
        checked = tuple(_check_in_range(f"{dwhere}[{i}]", spec, v) for i, v in enumerate(args))
    else:
        if spec.kind is not float:
            raise ConfigError(dwhere, f"{name} is a {spec.kind.__name__} parameter: use `values`")
        if len(args) != 2:
            raise ConfigError(dwhere, f"expected 2 numbers, got {len(args)}")
        a, b = (_number(f"{dwhere}[{i}]", v) for i, v in enumerate(args))
        if dist == "normal":
            if b <= 0.0:
                raise ConfigError(f"{dwhere}[1]", f"the standard deviation must be positive, got {b}")
            _check_in_range(f"{dwhere}[0]", spec, a)
        else:
            if b <= a:
                raise ConfigError(dwhere, f"expected [low, high] with low < high, got {args}")
            if dist == "log_uniform" and a <= 0.0:
                raise ConfigError(f"{dwhere}[0]", f"log_uniform needs a positive low bound, got {a}")
            if of is None:
                _check_in_range(f"{dwhere}[0]", spec, a)
                _check_in_range(f"{dwhere}[1]", spec, b)
        checked = (a, b)
    entries: tuple[int | None, ...]
    if spec.length == PER_JOINT:
        joints = body.get("joints", list(range(1, len(joint_names) + 1)))
        if (not isinstance(joints, list) or not joints or len(set(joints)) != len(joints)
                or not all(isinstance(j, int) and not isinstance(j, bool) and 1 <= j <= len(joint_names)
                           for j in joints)):
            raise ConfigError(f"{where}.joints", f"expected distinct joint numbers 1..{len(joint_names)}, "
                              f"got {joints!r}")
        entries = tuple(j - 1 for j in joints)
    else:
        if "joints" in body:
            raise ConfigError(f"{where}.joints", f"{name} is not a per-joint parameter")
        entries = (None,)
    if of is not None and earlier[of].entries not in (entries, (None,)):
        raise ConfigError(f"{where}.of", f"{of} spreads other entries (joints) than this parameter")
    return Parameter(key, node, name, spec, dist, checked, entries, of)


def _parse_fixed(raw: Any, n: int) -> tuple[tuple[str, str, Any], ...]:
    """The spec's ``set:`` mapping, each value checked against its parameter."""
    if raw is None:
        return ()
    if not isinstance(raw, dict):
        raise ConfigError("set", f"expected a mapping of <node>.<parameter> to a value, got {raw!r}")
    out = []
    for key, value in raw.items():
        node, _, name = str(key).partition(".")
        if node not in NODES or not name:
            raise ConfigError(f"set.{key}", f"expected <node>.<parameter> with node one of {', '.join(NODES)}")
        specs = _specs_of(node)
        if name not in specs:
            raise ConfigError(f"set.{key}", f"unknown parameter {name!r} of {node}")
        check_value(specs[name], value, n, f"set.{key}")
        out.append((node, name, value))
    return tuple(out)


def parse_spec(doc: Any, sections: dict[str, dict[str, Any]]) -> CampaignSpec:
    """Validate a spec document (the loaded YAML) against the params file's ``sections``."""
    if not isinstance(doc, dict):
        raise ConfigError("spec", "a campaign spec is a YAML mapping (controllers, duration, samples, seed, "
                          "parameters)")
    for key in doc:
        if key not in TOP_KEYS:
            raise ConfigError(str(key), f"unknown key; expected one of {', '.join(TOP_KEYS)}")
    controllers = doc.get("controllers")
    if not isinstance(controllers, list) or not controllers:
        raise ConfigError("controllers", f"expected a non-empty list of {', '.join(CONTROLLER_TYPES)}")
    for i, c in enumerate(controllers):
        if c not in CONTROLLER_TYPES:
            raise ConfigError(f"controllers[{i}]", f"unknown controller {c!r}; one of {', '.join(CONTROLLER_TYPES)}")
    if len(set(controllers)) != len(controllers):
        raise ConfigError("controllers", "each controller once")
    if "duration" not in doc:
        raise ConfigError("duration", "missing: simulated seconds per run")
    duration = _number("duration", doc["duration"])
    if duration <= 0.0:
        raise ConfigError("duration", f"must be > 0, got {duration}")
    grid = doc.get("grid", False)
    if not isinstance(grid, bool):
        raise ConfigError("grid", f"expected true or false, got {grid!r}")
    samples = doc.get("samples")
    if grid:
        if samples is not None:
            raise ConfigError("samples", "give either samples or grid: true, not both")
        samples = 0
    elif isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ConfigError("samples", f"expected a positive integer (or grid: true), got {samples!r}")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError("seed", f"expected a non-negative integer, got {seed!r}")
    raw = doc.get("parameters")
    if not isinstance(raw, dict) or not raw:
        raise ConfigError("parameters", "expected a mapping of <node>.<parameter> to a distribution")
    joint_names = list(node_params(sections, "plant").get("joint_names") or [])
    joint_count({"joint_names": joint_names})
    parsed: dict[str, Parameter] = {}
    for k, v in raw.items():
        parsed[str(k)] = _parse_parameter(str(k), v, joint_names, grid, parsed)
    params = tuple(parsed.values())
    fixed = _parse_fixed(doc.get("set"), len(joint_names))
    spec = CampaignSpec(tuple(controllers), duration, int(samples), grid, seed, params, tuple(joint_names), fixed)
    if grid:
        spec = CampaignSpec(spec.controllers, duration, len(spec.draws()), grid, seed, params, spec.joint_names,
                            fixed)
    _check_draws(spec)
    return spec


def _check_draws(spec: CampaignSpec) -> None:
    """Every drawn value within its parameter's range (a normal draw can leave it)."""
    names = list(spec.joint_names)
    for d, draw in enumerate(spec.draws()):
        for p in spec.parameters:
            values = spec.values(p, draw)
            for c, value in zip(p.columns(names), values if isinstance(values, list) else [values], strict=True):
                try:
                    _check_in_range(f"parameters.{p.key}", p.spec, value)
                except ConfigError as exc:
                    raise ConfigError(f"parameters.{p.key}", f"draw {d} gives {c} = {value!r}, {exc.message}; "
                                      "narrow the distribution") from None


def load_spec(path: str | Path, sections: dict[str, dict[str, Any]]) -> tuple[CampaignSpec, str]:
    """Read and validate a spec file; returns the spec and its text (kept with the results)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read the campaign spec: {exc.strerror}") from exc
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), f"not valid YAML: {' '.join(str(exc).split())}") from exc
    return parse_spec(doc, sections), text
