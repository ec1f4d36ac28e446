"""The study spec: parsing, validation, the design (grids, random and Latin-hypercube
draws, distributions) and the seeds; one validated configuration per sample.

A study spec (docs/studies.md) reads::

    [study]
    name = "observer-robustness"
    seed = 2024          # the study seed: every sample's draws and seed derive from it
    samples = 40         # draws of the random parameters (or replicates)

    [base]
    config = "base.toml"                     # optional, relative to the spec
    set = { "simulation.duration" = 24.0 }   # dotted overrides, as --set

    [[parameter]]                            # a grid axis
    key = "controller.friction_compensation"
    values = [true, false]

    [[parameter]]                            # the plant differs from the model by -20..+20 %
    name = "friction_factor"
    keys = ["friction.plus.F_c", "friction.plus.F_s", "friction.minus.F_c", "friction.minus.F_s"]
    target = "plant"                         # plant | controller | both (default both)
    relative = true                          # the values are factors of the base value
    range = [0.8, 1.2]
    sampling = "lhs"                         # grid (with steps) | random | lhs

    [[parameter]]                            # Monte Carlo draws from a distribution
    key = "arm.link2.mass"
    target = "plant"
    distribution = "normal"                  # uniform | normal | lognormal
    mean = 10.0
    std = 2.0
    truncate = [5.0, 15.0]

Targets. A plant key (sections arm, cylinder, valve, friction) names what the rig *is*;
the controller's own model believes the same unless ``controller.model_error`` says
otherwise (:func:`hydrocascade.config.controller_model_config`). ``target = "both"``
(the default) changes plant and belief together; ``"plant"`` changes only the rig (the
controller keeps believing the base value: model error); ``"controller"`` changes only
what the controller believes (through ``controller.model_error.<key>``). With
``relative = true`` a value is a factor of the base value of what it targets, so
"the plant differs from the model by x %" is ``target = "plant"``, ``relative = true``,
``values = [1 - x/100, 1 + x/100]``. A key written as ``controller.model_error.<plant
key>`` is the same as that plant key with ``target = "controller"``.

Samples. The grid axes (``values``, or ``range`` with ``steps``) form a full factorial
design (the first parameter varies slowest); every grid point is run with the
``study.samples`` draws d = 0 .. samples-1 of the random parameters (``sampling =
"random"`` or ``"lhs"``, a uniform ``range`` or a ``distribution``). Sample index
i = grid_point * samples + d. Seeds: ``numpy.random.SeedSequence(study.seed)`` spawns
one child per draw (with ``study.paired = false``: per sample); a draw's random values
and its seed (written into ``sensors.seed`` unless ``study.sensor_seed = false``) come
from that child only, so they do not depend on which other samples run, nor in which
order. Paired draws (the default) give every grid point the same draws: common random
numbers, so that "with and without compensation" is compared on the same model errors.
Latin-hypercube parameters stratify each axis over the draws (one random permutation
per parameter from a second child of the study seed, the position inside the stratum
from the draw's child).

Every sample's configuration is validated by :mod:`hydrocascade.config` before anything
runs or is written; a bad spec raises :class:`~hydrocascade.config.ConfigError` naming
the table, key, value and what is allowed (exit status 2).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from ..config import (
    PLANT_SECTIONS,
    Config,
    ConfigError,
    config_from_dict,
    describe,
    load_config,
    read_input_file,
    to_dict,
    to_toml,
)
from .results import FIXED_COLUMNS, METRIC_PREFIXES

__all__ = ["Parameter", "Study", "Sample", "load_study", "load_study_text", "TARGETS",
           "DISTRIBUTIONS", "SAMPLINGS"]

TARGETS = ("plant", "controller", "both")
DISTRIBUTIONS = ("uniform", "normal", "lognormal")
SAMPLINGS = ("grid", "random", "lhs")
MODEL_ERROR = "controller.model_error."
#: the prefix of a controller's own parameters (checked when each sample is built)
PARAMS = "controller.params."

_STUDY_KEYS = {"name": "a name for the study (default: the spec file's stem)",
               "seed": "the study seed (integer >= 0, default 0)",
               "samples": "draws of the random parameters, or replicates (default 1)",
               "paired": "every grid point gets the same draws (default true)",
               "sensor_seed": "write each sample's seed into sensors.seed (default true)",
               "gain_conditions": "evaluate Eq. 19/20 for each sample (default true)",
               "description": "free text"}
_BASE_KEYS = ("config", "set")
_PARAM_KEYS = ("key", "keys", "name", "target", "relative", "values", "range", "steps", "log",
               "sampling", "distribution", "low", "high", "mean", "std", "median", "sigma",
               "truncate")
_PLOT_KEYS = ("kind", "x", "y", "metric", "by", "file", "title", "logx", "logy", "logc",
              "where", "threshold")
_DIST_PARAMS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                "lognormal": ("median", "sigma")}


# ------------------------------------------------------------------------- helpers
def _unknown(where: str, key: str, allowed) -> ConfigError:
    allowed = list(allowed)
    guess = difflib.get_close_matches(key, allowed, n=1, cutoff=0.5)
    hint = f"; did you mean '{guess[0]}'?" if guess else ""
    return ConfigError(f"{where}: unknown key '{key}'{hint} (allowed: {', '.join(allowed)})")


def _number(where: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


@functools.lru_cache(maxsize=1)
def _config_keys() -> tuple[str, ...]:
    """Every dotted configuration key (``hydrocascade config``'s)."""
    return tuple(k for k, *_ in describe()
                 if k not in ("controller.model_error", "controller.params"))


@functools.lru_cache(maxsize=1)
def _defaults() -> dict:
    return to_dict(Config())


def _get(data: dict, key: str):
    node = data
    for p in key.split("."):
        node = node[p]
    return node


def _get_opt(data: dict, key: str):
    """The value at ``key``, or None where the table has no such key."""
    try:
        return _get(data, key)
    except (KeyError, TypeError):
        return None


def _set(data: dict, key: str, value) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {}) if key.startswith(PARAMS) else node[p]
    node[parts[-1]] = value


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# ----------------------------------------------------------------------- parameters
@dataclass
class Parameter:
    """One axis of a study: a grid axis or a random parameter."""

    name: str
    keys: tuple[str, ...]
    target: str = "both"
    relative: bool = False
    sampling: str = "grid"  # grid | random | lhs
    values: list | None = None  # grid values
    distribution: str | None = None  # random: uniform | normal | lognormal
    args: dict = field(default_factory=dict)  # distribution parameters
    truncate: tuple[float, float] | None = None

    @property
    def is_grid(self) -> bool:
        return self.sampling == "grid"

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["keys"] = list(self.keys)
        return d

    def ppf(self, u: float) -> float:
        """The value at quantile ``u`` of the (truncated) distribution (inverse CDF)."""
        a = self.args
        if self.distribution == "uniform":
            lo, hi = a["low"], a["high"]
            if self.truncate:
                lo, hi = max(lo, self.truncate[0]), min(hi, self.truncate[1])
            return lo + u * (hi - lo)
        nd, log = self._normal()
        if self.truncate:
            lo, hi = self.truncate
            if log:
                lo, hi = (math.log(lo) if lo > 0 else -math.inf), math.log(hi)
            c_lo = nd.cdf(lo) if math.isfinite(lo) else 0.0
            c_hi = nd.cdf(hi)
            u = c_lo + u * (c_hi - c_lo)
        u = min(max(u, 1e-300), 1.0 - 1e-16)
        x = nd.inv_cdf(u)
        return math.exp(x) if log else x

    def _normal(self) -> tuple[NormalDist, bool]:
        a = self.args
        if self.distribution == "normal":
            return NormalDist(a["mean"], a["std"]), False
        return NormalDist(math.log(a["median"]), a["sigma"]), True


def _parse_parameter(i: int, raw: Any, keys_info: tuple[str, ...]) -> Parameter:
    where = f"parameter {i + 1}"
    if isinstance(raw, dict) and isinstance(raw.get("name", raw.get("key")), str):
        where += f" ({raw.get('name', raw.get('key'))})"
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a table ([[parameter]]), got {raw!r}")
    for k in raw:
        if k not in _PARAM_KEYS:
            raise _unknown(where, k, _PARAM_KEYS)
    if ("key" in raw) == ("keys" in raw):
        raise ConfigError(f"{where}: give either key = \"dotted.key\" or keys = [...] (the "
                          "same value for several keys)")
    keys = [raw["key"]] if "key" in raw else raw["keys"]
    if not isinstance(keys, list) or not keys or not all(isinstance(k, str) for k in keys):
        raise ConfigError(f"{where}: keys must be a non-empty list of dotted keys, got {keys!r}")
    target = raw.get("target", None)
    if target is not None and target not in TARGETS:
        raise ConfigError(f"{where}: target = {target!r} is not allowed: one of "
                          f"{', '.join(repr(t) for t in TARGETS)}")
    resolved = []
    for key in keys:
        t = target
        if key.startswith(MODEL_ERROR):
            if t not in (None, "controller"):
                raise ConfigError(f"{where}: key '{key}' is the controller's model already; "
                                  f"target = {t!r} contradicts it (leave target out or say "
                                  "'controller')")
            key, t = key[len(MODEL_ERROR):], "controller"
        if key not in keys_info and not key.startswith(PARAMS):
            allowed = list(keys_info)
            guess = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
            hint = f"; did you mean '{guess[0]}'?" if guess else \
                " (hydrocascade config lists every key)"
            raise ConfigError(f"{where}: unknown configuration key '{key}'{hint}")
        t = t or "both"
        if t != "both" and key.split(".")[0] not in PLANT_SECTIONS:
            raise ConfigError(f"{where}: target = {t!r} for '{key}': only plant keys (sections "
                              f"{', '.join(PLANT_SECTIONS)}) can differ between the plant and "
                              "the controller's model; use target = 'both' (or leave it out)")
        resolved.append((key, t))
    targets = {t for _, t in resolved}
    if len(targets) > 1:
        raise ConfigError(f"{where}: its keys have different targets ({sorted(targets)}); "
                          "give them one target")
    target = targets.pop()
    keys_t = tuple(k for k, _ in resolved)
    if len(set(keys_t)) != len(keys_t):
        raise ConfigError(f"{where}: a key is listed twice in keys = {keys!r}")
    relative = raw.get("relative", False)
    if not isinstance(relative, bool):
        raise ConfigError(f"{where}: relative must be true or false, got {relative!r}")
    if "name" in raw:
        name = raw["name"]
        if not isinstance(name, str) or not name.strip():
            raise ConfigError(f"{where}: name must be a non-empty string, got {name!r}")
    elif len(keys_t) == 1:
        side = "model" if target == "controller" else "plant"
        name = keys_t[0] if target == "both" else f"{side}:{keys_t[0]}"
    else:
        raise ConfigError(f"{where}: a parameter with several keys needs a name (its column "
                          "in the results)")
    if name in FIXED_COLUMNS or any(name == p or name.startswith(p) for p in METRIC_PREFIXES
                                     if p.endswith(".")) or name in METRIC_PREFIXES:
        raise ConfigError(f"{where}: name = {name!r} collides with a result column; choose "
                          "another name")

    sampling = raw.get("sampling")
    if sampling is not None and sampling not in SAMPLINGS:
        raise ConfigError(f"{where}: sampling = {sampling!r} is not allowed: one of "
                          f"{', '.join(repr(s) for s in SAMPLINGS)}")
    has_values, has_range = "values" in raw, "range" in raw
    dist = raw.get("distribution")
    if sum((has_values, dist is not None)) > 1 or (has_values and has_range):
        raise ConfigError(f"{where}: give one of values = [...], range = [lo, hi] or "
                          "distribution = ...")
    if not (has_values or has_range or dist is not None):
        raise ConfigError(f"{where}: nothing to vary: give values = [...], range = [lo, hi] "
                          "(with steps for a grid) or distribution = ...")
    p = Parameter(name=name, keys=keys_t, target=target, relative=relative)
    if has_values:
        vals = raw["values"]
        if not isinstance(vals, list):
            raise ConfigError(f"{where}: values must be a list, got {vals!r}")
        if not vals:
            raise ConfigError(f"{where}: values = []: an empty list (nothing to run)")
        if sampling not in (None, "grid"):
            raise ConfigError(f"{where}: values = [...] is a grid; sampling = {sampling!r} "
                              "needs range = [lo, hi] or a distribution")
        for v in vals:
            if isinstance(v, (dict, list)):
                raise ConfigError(f"{where}: values must be scalars, got {v!r}")
            if relative and not _is_number(v):
                raise ConfigError(f"{where}: relative = true needs numeric factors, got {v!r}")
            if _is_number(v) and not math.isfinite(v):
                raise ConfigError(f"{where}: values must be finite, got {v!r}")
        p.values = list(vals)
        p.sampling = "grid"
        return p
    if has_range:
        rng = raw["range"]
        if (not isinstance(rng, list) or len(rng) != 2
                or not all(_is_number(x) and math.isfinite(x) for x in rng)):
            raise ConfigError(f"{where}: range must be [lo, hi] (two finite numbers), got "
                              f"{rng!r}")
        lo, hi = float(rng[0]), float(rng[1])
        if not lo < hi:
            raise ConfigError(f"{where}: range = [{rng[0]}, {rng[1]}] is empty: lo must be "
                              "smaller than hi")
        if dist is not None and dist != "uniform":
            takes = ", ".join(_DIST_PARAMS.get(dist, ()))
            raise ConfigError(f"{where}: range = [lo, hi] is uniform; for distribution = "
                              f"{dist!r} give its parameters ({takes}) and truncate = [lo, hi]")
        if "steps" in raw:
            if sampling not in (None, "grid"):
                raise ConfigError(f"{where}: steps makes a grid; leave it out for sampling = "
                                  f"{sampling!r}")
            steps = raw["steps"]
            if isinstance(steps, bool) or not isinstance(steps, int) or steps < 2:
                raise ConfigError(f"{where}: steps = {steps!r}: expected an integer >= 2")
            log = raw.get("log", False)
            if not isinstance(log, bool):
                raise ConfigError(f"{where}: log must be true or false, got {log!r}")
            if log and not lo > 0:
                raise ConfigError(f"{where}: log = true needs a positive range, got "
                                  f"[{rng[0]}, {rng[1]}]")
            vals = np.geomspace(lo, hi, steps) if log else np.linspace(lo, hi, steps)
            # 12 significant digits: 300.0, not 300.0000000000001 (the grid is for people)
            p.values = [float(f"{v:.12g}") for v in vals]
            p.sampling = "grid"
            return p
        if sampling == "grid":
            raise ConfigError(f"{where}: a grid over range = [lo, hi] needs steps = N")
        if "log" in raw:
            raise ConfigError(f"{where}: log = true is for grids (range with steps)")
        p.sampling = sampling or "random"
        p.distribution = "uniform"
        p.args = {"low": lo, "high": hi}
        return p
    # a distribution
    if not isinstance(dist, str) or dist not in DISTRIBUTIONS:
        guess = difflib.get_close_matches(str(dist), DISTRIBUTIONS, n=1, cutoff=0.5)
        hint = f"; did you mean '{guess[0]}'?" if guess else ""
        raise ConfigError(f"{where}: unknown distribution {dist!r}{hint} (allowed: "
                          f"{', '.join(DISTRIBUTIONS)})")
    if sampling == "grid":
        raise ConfigError(f"{where}: a distribution is sampled: sampling = 'random' or 'lhs'")
    need = _DIST_PARAMS[dist]
    for k in ("low", "high", "mean", "std", "median", "sigma"):
        if k in raw and k not in need:
            raise ConfigError(f"{where}: {k} is not a parameter of distribution {dist!r} "
                              f"(it takes {', '.join(need)})")
    for k in need:
        if k not in raw:
            raise ConfigError(f"{where}: distribution {dist!r} needs {k} (it takes "
                              f"{', '.join(need)})")
    args = {k: _number(f"{where}: {k}", raw[k]) for k in need}
    if dist == "uniform" and not args["low"] < args["high"]:
        raise ConfigError(f"{where}: low = {args['low']}, high = {args['high']} is an empty "
                          "range: low must be smaller than high")
    if dist == "normal" and not args["std"] > 0:
        raise ConfigError(f"{where}: std = {args['std']}: must be > 0")
    if dist == "lognormal":
        if not args["median"] > 0:
            raise ConfigError(f"{where}: median = {args['median']}: must be > 0")
        if not args["sigma"] > 0:
            raise ConfigError(f"{where}: sigma = {args['sigma']}: must be > 0 (the standard "
                              "deviation of the logarithm)")
    p.sampling = sampling or "random"
    p.distribution = dist
    p.args = args
    if "truncate" in raw:
        tr = raw["truncate"]
        if (not isinstance(tr, list) or len(tr) != 2
                or not all(_is_number(x) and not math.isnan(x) for x in tr)):
            raise ConfigError(f"{where}: truncate must be [lo, hi], got {tr!r}")
        lo, hi = float(tr[0]), float(tr[1])
        if not lo < hi:
            raise ConfigError(f"{where}: truncate = [{tr[0]}, {tr[1]}] is empty: lo must be "
                              "smaller than hi")
        p.truncate = (lo, hi)
        if dist == "uniform":
            if max(lo, args["low"]) >= min(hi, args["high"]):
                raise ConfigError(f"{where}: truncate = [{lo}, {hi}] leaves nothing of "
                                  f"[{args['low']}, {args['high']}]")
        else:
            nd, log = p._normal()
            a = (math.log(lo) if lo > 0 else -math.inf) if log else lo
            b = (math.log(hi) if hi > 0 else -math.inf) if log else hi
            mass = nd.cdf(b) - (nd.cdf(a) if math.isfinite(a) else 0.0) if math.isfinite(b) \
                else 0.0
            if not mass > 1e-12:
                raise ConfigError(f"{where}: truncate = [{lo}, {hi}] holds no probability of "
                                  f"the {dist} distribution ({args})")
    return p


# ----------------------------------------------------------------------------- study
@dataclass
class Sample:
    """One run of a study: its index, coordinates, values and configuration."""

    index: int
    grid_point: int
    draw: int
    seed: int
    values: dict  # parameter name -> value (as given: factors if relative)
    config: Config
    config_toml: str

    @property
    def config_sha(self) -> str:
        return _sha(self.config_toml)


@dataclass
class Study:
    """A parsed, validated study spec."""

    name: str
    seed: int
    n_draws: int
    paired: bool
    sensor_seed: bool
    gain_conditions: bool
    parameters: list[Parameter]
    base: Config
    base_data: dict
    plots: list[dict]
    spec_text: str = ""
    spec_path: Path | None = None
    description: str = ""

    # -------------------------------------------------------------- design
    @property
    def grid(self) -> list[Parameter]:
        return [p for p in self.parameters if p.is_grid]

    @property
    def random(self) -> list[Parameter]:
        return [p for p in self.parameters if not p.is_grid]

    @property
    def n_grid(self) -> int:
        return math.prod(len(p.values) for p in self.grid) if self.grid else 1

    def __len__(self) -> int:
        return self.n_grid * self.n_draws

    def _streams(self) -> int:
        """How many independent random streams (draws) the study needs."""
        return self.n_draws if self.paired else len(self)

    def seed_sequence(self, stream: int) -> np.random.SeedSequence:
        """The child of the study seed for one draw (paired) or one sample (unpaired).

        ``SeedSequence(seed).spawn(2)[0].spawn(n)[k]``: the same child for stream k
        whatever n (spawn keys only), so a sample's randomness depends on (seed, k) alone.
        """
        draws_root = np.random.SeedSequence(self.seed, spawn_key=(0,))
        return np.random.SeedSequence(draws_root.entropy, spawn_key=draws_root.spawn_key +
                                      (stream,))

    def _lhs_permutation(self, j: int) -> np.ndarray:
        """The stratum of every stream for the j-th random parameter (Latin hypercube)."""
        ss = np.random.SeedSequence(self.seed, spawn_key=(1, j))
        return np.random.default_rng(ss).permutation(self._streams())

    def sample_coordinates(self, index: int) -> tuple[int, int, int]:
        """(grid point, draw, random stream) of sample ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} of a study of {len(self)}")
        g, d = divmod(index, self.n_draws)
        return g, d, (d if self.paired else index)

    def sample_values(self, index: int) -> tuple[dict, int]:
        """The parameter values of sample ``index`` and its seed (no other sample needed)."""
        g, d, stream = self.sample_coordinates(index)
        values = {}
        grid = self.grid
        if grid:
            sizes = [len(p.values) for p in grid]
            coords = np.unravel_index(g, sizes) if sizes else ()
            for p, c in zip(grid, coords, strict=True):
                values[p.name] = p.values[int(c)]
        ss = self.seed_sequence(stream)
        v_ss, s_ss = ss.spawn(2)
        seed = int(s_ss.generate_state(1, np.uint32)[0])
        rand = self.random
        if rand:
            u = np.random.default_rng(v_ss).random(len(rand))
            for j, p in enumerate(rand):
                uj = float(u[j])
                if p.sampling == "lhs":
                    perm = self._lhs_permutation(j)
                    uj = (float(perm[stream]) + uj) / self._streams()
                values[p.name] = p.ppf(uj)
        ordered = {p.name: values[p.name] for p in self.parameters}
        return ordered, seed

    def sample(self, index: int) -> Sample:
        """Sample ``index`` with its validated configuration."""
        g, d, _ = self.sample_coordinates(index)
        values, seed = self.sample_values(index)
        data = self._apply(values, seed)
        try:
            cfg = config_from_dict(data)
        except ConfigError as e:
            shown = ", ".join(f"{k} = {_fmt(v)}" for k, v in values.items())
            raise ConfigError(f"sample {index} ({shown}): {e}") from None
        return Sample(index, g, d, seed, values, cfg, to_toml(cfg))

    def samples(self) -> list[Sample]:
        return [self.sample(i) for i in range(len(self))]

    def _apply(self, values: dict, seed: int) -> dict:
        data = copy.deepcopy(self.base_data)
        base_err = dict(self.base_data["controller"]["model_error"])
        plant: dict[str, Any] = {}
        model: dict[str, Any] = {}
        for p in self.parameters:
            v = values[p.name]
            for key in p.keys:
                pb = _get(self.base_data, key) if not key.startswith(PARAMS) else \
                    _get_opt(self.base_data, key)
                mb = base_err.get(key, pb)
                if p.target in ("plant", "both"):
                    plant[key] = v * pb if p.relative else v
                if p.target == "controller" or (p.target == "both" and key in base_err):
                    model[key] = v * mb if p.relative else v
                elif p.target == "plant" and key not in model:
                    model[key] = mb  # the controller keeps believing the base value
        for key, v in plant.items():
            _set(data, key, _typed(key, v))
        err = data["controller"]["model_error"]
        for key, v in model.items():
            v = _typed(key, v)
            p_val = _get(data, key)
            if v == p_val and key not in base_err:
                err.pop(key, None)
            else:
                err[key] = v
        if self.sensor_seed and not any("sensors.seed" in p.keys for p in self.parameters):
            data["sensors"]["seed"] = seed
        return data

    def fingerprint(self, samples: list[Sample]) -> str:
        return _sha("\n".join(s.config_sha for s in samples))

    def describe(self) -> dict:
        return {"name": self.name, "seed": self.seed, "samples": len(self),
                "grid_points": self.n_grid, "draws": self.n_draws, "paired": self.paired,
                "sensor_seed": self.sensor_seed, "gain_conditions": self.gain_conditions,
                "parameters": [p.as_dict() for p in self.parameters],
                "description": self.description}


def _typed(key: str, v):
    """Integer keys get rounded draws (encoder counts, delay samples)."""
    if isinstance(v, float):
        base = _get_opt(_defaults(), key)
        if isinstance(base, int) and not isinstance(base, bool) and math.isfinite(v):
            return int(round(v))
    return v


def _fmt(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) else repr(v)


def load_study(path: str | Path, overrides: list[str] | None = None) -> Study:
    """Parse and validate a study spec; every sample's configuration is checked."""
    path = Path(path)
    return load_study_text(read_input_file(path, "study spec"), overrides, source=path)


def load_study_text(text: str, overrides: list[str] | None = None,
                    source: str | Path = "<spec>") -> Study:
    src = Path(source) if not isinstance(source, Path) else source
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None
    for k in raw:
        if k not in ("study", "base", "parameter", "plot"):
            raise _unknown(f"{source}", k, ("study", "base", "parameter", "plot"))
    st = raw.get("study", {})
    if not isinstance(st, dict):
        raise ConfigError(f"{source}: [study] must be a table")
    for k in st:
        if k not in _STUDY_KEYS:
            raise _unknown("[study]", k, _STUDY_KEYS)
    name = st.get("name", src.stem if str(source) != "<spec>" else "study")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"[study] name = {name!r}: expected a non-empty string")
    seed = st.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"[study] seed = {seed!r}: expected an integer >= 0")
    flags = {}
    for k, default in (("paired", True), ("sensor_seed", True), ("gain_conditions", True)):
        flags[k] = st.get(k, default)
        if not isinstance(flags[k], bool):
            raise ConfigError(f"[study] {k} = {flags[k]!r}: expected true or false")

    base = raw.get("base", {})
    if not isinstance(base, dict):
        raise ConfigError(f"{source}: [base] must be a table")
    for k in base:
        if k not in _BASE_KEYS:
            raise _unknown("[base]", k, _BASE_KEYS)
    over: list[str] = []
    bset = base.get("set", {})
    if not isinstance(bset, dict):
        raise ConfigError("[base] set must be a table of dotted keys, e.g. set = "
                          "{ \"simulation.duration\" = 12.0 }")
    for k, v in _flatten_set(bset):
        over.append(f"{k}={_toml_value(v)}")
    over += list(overrides or [])
    cfg_path = base.get("config")
    if cfg_path is not None:
        if not isinstance(cfg_path, str):
            raise ConfigError(f"[base] config = {cfg_path!r}: expected a path")
        p = Path(cfg_path)
        if not p.is_absolute() and str(source) != "<spec>":
            p = src.parent / p
        cfg_path = p
    try:
        base_cfg = load_config(cfg_path, over)
    except ConfigError as e:
        raise ConfigError(f"[base]: {e}") from None
    base_data = to_dict(base_cfg)

    raw_params = raw.get("parameter", [])
    if not isinstance(raw_params, list):
        raise ConfigError(f"{source}: parameters are [[parameter]] tables")
    keys_info = _config_keys()
    params = [_parse_parameter(i, r, keys_info) for i, r in enumerate(raw_params)]
    names = [p.name for p in params]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigError(f"parameters: the name {sorted(dup)[0]!r} is used twice (each "
                          "parameter is a column: give one a name = ...)")
    for p in params:
        for key in p.keys:
            if p.relative and not _is_number(_get_opt(base_data, key)):
                raise ConfigError(f"parameter {p.name!r}: relative = true, but '{key}' is not "
                                  f"a number (base value {_get_opt(base_data, key)!r})")
            if p.relative and p.target in ("controller", "both"):
                mb = base_data["controller"]["model_error"].get(key)
                if mb is not None and not _is_number(mb):
                    raise ConfigError(f"parameter {p.name!r}: relative = true, but the base's "
                                      f"model_error '{key}' is {mb!r}")
    claimed: dict[tuple[str, str], str] = {}
    for p in params:
        sides = ("plant", "controller") if p.target == "both" else (p.target,)
        for key in p.keys:
            for side in sides:
                if (key, side) in claimed:
                    raise ConfigError(f"parameters {claimed[(key, side)]!r} and {p.name!r} "
                                      f"both set '{key}' for the {side}")
                claimed[(key, side)] = p.name
    has_random = any(not p.is_grid for p in params)
    n = st.get("samples", None)
    if n is None:
        if has_random:
            raise ConfigError("[study] samples: needed for random, Latin-hypercube or "
                              "distribution parameters (how many draws)")
        n = 1
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"[study] samples = {n!r}: expected an integer >= 1")
    plots = raw.get("plot", [])
    if not isinstance(plots, list):
        raise ConfigError(f"{source}: plots are [[plot]] tables")
    for i, pl in enumerate(plots):
        if not isinstance(pl, dict):
            raise ConfigError(f"plot {i + 1}: expected a table")
        for k in pl:
            if k not in _PLOT_KEYS:
                raise _unknown(f"plot {i + 1}", k, _PLOT_KEYS)
        kind = pl.get("kind", "metric")
        if kind not in ("metric", "gain_map"):
            raise ConfigError(f"plot {i + 1}: kind = {kind!r}: one of 'metric', 'gain_map'")
        if kind == "metric" and "x" not in pl:
            raise ConfigError(f"plot {i + 1}: a metric plot needs x = \"<parameter>\"")
        for ax in ("x", "y", "by"):
            if ax in pl and pl[ax] not in names:
                raise _unknown(f"plot {i + 1}: {ax} (a parameter)", pl[ax], names)
    study = Study(name=name, seed=seed, n_draws=n, paired=flags["paired"],
                  sensor_seed=flags["sensor_seed"], gain_conditions=flags["gain_conditions"],
                  parameters=params, base=base_cfg, base_data=base_data, plots=plots,
                  spec_text=text, spec_path=src if str(source) != "<spec>" else None,
                  description=str(st.get("description", "")))
    if len(study) > 1_000_000:
        raise ConfigError(f"the study has {len(study)} samples: more than 1e6")
    return study


def _flatten_set(d: dict, prefix: str = ""):
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not key.endswith("model_error"):
            yield from _flatten_set(v, key + ".")
        else:
            yield key, v


def _toml_value(v) -> str:
    import tomli_w

    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()

