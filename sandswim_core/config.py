"""Run configuration (CONTRACT §5): the one schema, loaded and validated in one place.

A run configuration is YAML with sections ``robot``, ``servo``, ``wave``, ``medium``, ``camera``
(required, defaults merged in) and the optional ``sim`` and ``dem`` sections. Known keys are
type- and range-checked, and a bad one raises :class:`ConfigError` naming the key, its value and
the allowed range, e.g. ``wave.frequency = -1.0: must be in (0, 20] Hz``.

The schema knows every key the code reads (:data:`OPTIONAL_KEYS` lists the optional ones such
as ``camera.height``), so a misspelt key is an error naming the closest valid one
(``wave.frequncy: unknown key; did you mean wave.frequency?``) instead of a run that silently
uses the default. Other extra keys are allowed (CONTRACT §5): a key that is not close to any
valid one is kept with a warning (``robot.material: not a key sandswim reads; kept as an
annotation``). User annotations go under an ``extra:`` mapping or in keys starting with ``x-``
(at any level), which are kept silently. All of them are kept (``RunConfig.extra`` and each
section's ``extra``) and travel with the config on ``/sandswim/run_config``.

Every component reads its parameters from here, so a run is reproduced from its config file
(the same YAML travels in every bag on ``/sandswim/run_config``).
"""
from __future__ import annotations

import copy
import difflib
import logging
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import yaml

from .constants import SERVO_MODELS
from .errors import ConfigError

PRESET_DIR = Path(__file__).with_name("presets")

#: The embedded default configuration: the seed's 7-segment robot (CONTRACT §5).
DEFAULT_CONFIG_YAML = """\
robot:   {segments: 7, length: 0.48, width: 0.028, height: 0.054, mass: 0.83, depth: 0.04,
          mast_height: 0.08, start: {x: 0.30, y: 0.18, heading: 0.0}}
servo:   {model: HSR-5980SG, supply_voltage: 7.4, max_speed: 7.48, time_constant: 0.03,
          calibration: {center_us: 1500, us_per_rad: 572.96, min_us: 600, max_us: 2400}}
wave:    {motors: 6, periods: 1.0, frequency: 1.0, amplitude: 1.15, ramp_cycles: 0.5}
medium:  {model: rft, preset: plastic-6mm-reference}
camera:  {fps: 100}
"""


# --------------------------------------------------------------------------------------------
# Field specification
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Spec:
    """One config key: its type, allowed range (inclusive unless ``open_lo``/``open_hi``), unit."""

    kind: type
    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    open_lo: bool = False
    open_hi: bool = False
    choices: tuple | None = None

    def describe(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(str(c) for c in self.choices)
        if self.lo is None and self.hi is None:
            return f"a {self.kind.__name__}"
        lb = "(" if self.open_lo else "["
        rb = ")" if self.open_hi else "]"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        unit = f" {self.unit}" if self.unit else ""
        return f"in {lb}{lo}, {hi}{rb}{unit}"

    def check(self, key: str, value: Any) -> Any:
        """Return ``value`` converted to ``kind``, or raise ConfigError naming ``key``."""
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ConfigError(f"{key} = {value!r}: must be true or false")
            return value
        if self.kind is str:
            if not isinstance(value, str):
                raise ConfigError(f"{key} = {value!r}: must be a string, {self.describe()}")
            if self.choices is not None and value not in self.choices:
                raise ConfigError(f"{key} = {value!r}: must be {self.describe()}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} = {value!r}: must be a number {self.describe()}")
        if self.kind is int:
            if float(value) != int(value):
                raise ConfigError(f"{key} = {value!r}: must be an integer {self.describe()}")
            value = int(value)
        else:
            value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key} = {value!r}: must be a finite number {self.describe()}")
        if self.choices is not None and value not in self.choices:
            raise ConfigError(f"{key} = {value!r}: must be {self.describe()}")
        too_low = self.lo is not None and (value <= self.lo if self.open_lo else value < self.lo)
        too_high = self.hi is not None and (value >= self.hi if self.open_hi else value > self.hi)
        if too_low or too_high:
            raise ConfigError(f"{key} = {value!r}: must be {self.describe()}")
        return value


def _num(lo=None, hi=None, unit="", open_lo=False, open_hi=False):
    return Spec(float, lo, hi, unit, open_lo, open_hi)


def _int(lo=None, hi=None, unit=""):
    return Spec(int, lo, hi, unit)


def _section(cls, key: str, raw: Any, specs: Mapping[str, Spec], **nested) -> Any:
    """Build dataclass ``cls`` from mapping ``raw`` checked against ``specs``.

    ``nested`` maps a key to a builder ``f(key_path, value)`` for sub-structures.
    Unknown keys go to the dataclass's ``extra`` dict.
    """
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{key} = {raw!r}: must be a mapping of keys to values")
    names = {f.name for f in fields(cls)} - {"extra"}
    values: dict[str, Any] = {}
    for name in names:
        path = f"{key}.{name}"
        if name not in raw:
            raise ConfigError(f"{path} is missing")
        if name in nested:
            values[name] = nested[name](path, raw[name])
        else:
            values[name] = specs[name].check(path, raw[name])
    optional = OPTIONAL_KEYS.get(key.split("[", 1)[0], {})
    extra = {}
    for k, v in raw.items():
        if k in names:
            continue
        path = f"{key}.{k}"
        if k in optional:
            extra[k] = v if optional[k] is None else optional[k].check(path, v)
        else:
            check_annotation(key, k, sorted(names | set(optional)))
            extra[k] = v
    values["extra"] = extra
    return cls(**values)


def is_annotation(key: Any) -> bool:
    """User annotations the schema does not check: ``extra`` and keys starting with ``x-``."""
    return isinstance(key, str) and (key == "extra" or key.startswith("x-"))


#: How alike (difflib ratio) an unknown key must be to a valid one to be taken for a misspelling
#: of it: "frequncy" / "frequency" 0.94, "hieght" / "height" 0.83, "wav" / "wave" 0.86.
TYPO_SIMILARITY = 0.8


def check_annotation(section: str, key: Any, valid: list[str]) -> None:
    """Check an unknown ``key`` of ``section``: a misspelling of a ``valid`` key raises
    ConfigError naming it; any other key is allowed (CONTRACT §5: extra keys) with a warning,
    annotations (see module doc) silently."""
    if is_annotation(key):
        return
    where = f"{section}.{key}" if section else str(key)
    close = difflib.get_close_matches(str(key), valid, n=1, cutoff=TYPO_SIMILARITY)
    if close:
        raise ConfigError(f"{where}: unknown key; did you mean "
                          f"{section + '.' if section else ''}{close[0]}? (annotations go under "
                          "'extra:' or in keys starting with 'x-')")
    logging.getLogger("sandswim.config").warning(
        "%s: not a key sandswim reads (valid: %s); kept as an annotation (put it under 'extra:' "
        "or start it with 'x-' to silence this)", where, ", ".join(valid))


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Start:
    """Initial body position (centroid of segment centres, m) and heading (rad), container frame."""

    x: float
    y: float
    heading: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Robot:
    """Robot geometry (m, kg). ``segments`` rigid segments S1 (head) .. SN+1 (tail)."""

    segments: int
    length: float
    width: float
    height: float
    mass: float
    depth: float
    mast_height: float
    start: Start
    extra: dict = field(default_factory=dict)

    @property
    def segment_length(self) -> float:
        """Length of one rigid segment (m): the body is divided evenly."""
        return self.length / self.segments


@dataclass(frozen=True)
class Calibration:
    """Angle -> pulse map of one servo: pulse_us = center_us + offset_us + direction*us_per_rad*angle."""

    center_us: float
    us_per_rad: float
    min_us: float
    max_us: float
    direction: int = 1
    offset_us: float = 0.0
    extra: dict = field(default_factory=dict)

    def angle_range(self) -> tuple[float, float]:
        """Joint angles (rad) whose pulses stay within [min_us, max_us]."""
        a = (self.min_us - self.center_us - self.offset_us) / (self.direction * self.us_per_rad)
        b = (self.max_us - self.center_us - self.offset_us) / (self.direction * self.us_per_rad)
        return (min(a, b), max(a, b))


@dataclass(frozen=True)
class Servo:
    """Servo model and the reference servo dynamics (CONTRACT §6)."""

    model: str
    supply_voltage: float
    max_speed: float
    time_constant: float
    calibration: tuple[Calibration, ...]
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Wave:
    """Eq. 3 parameters: ``motors`` N, ``periods`` xi, ``frequency`` f (Hz), ``amplitude`` beta0 (rad)."""

    motors: int
    periods: float
    frequency: float
    amplitude: float
    ramp_cycles: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Medium:
    """Granular medium: ``model`` (rft | dem) and a named ``preset`` from sandswim_core/presets."""

    model: str
    preset: str
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Camera:
    """Overhead camera: frame rate (frames/s)."""

    fps: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RunConfig:
    """A whole validated run configuration (CONTRACT §5)."""

    robot: Robot
    servo: Servo
    wave: Wave
    medium: Medium
    camera: Camera
    extra: dict = field(default_factory=dict)
    #: The mapping it was built from (after defaults were merged), for round-tripping to YAML.
    raw: dict = field(default_factory=dict, compare=False, repr=False)

    def to_yaml(self) -> str:
        """The configuration as YAML (what goes on ``/sandswim/run_config``)."""
        return yaml.safe_dump(self.raw, sort_keys=False)

    def with_changes(self, **sections: Mapping[str, Any]) -> "RunConfig":
        """A new validated config with some keys replaced, e.g. ``with_changes(wave={"frequency": 2})``."""
        raw = copy.deepcopy(self.raw)
        _deep_merge(raw, sections)
        return from_mapping(raw, merge_defaults=False)


ROBOT_SPECS = {
    "segments": _int(2, 200),
    "length": _num(0, 10, "m", open_lo=True),
    "width": _num(0, 1, "m", open_lo=True),
    "height": _num(0, 1, "m", open_lo=True),
    "mass": _num(0, 100, "kg", open_lo=True),
    "depth": _num(0, 1, "m (top of the robot below the surface; above the surface is not allowed)"),
    "mast_height": _num(0, 2, "m", open_lo=True),
}
START_SPECS = {"x": _num(-10, 10, "m"), "y": _num(-10, 10, "m"),
               "heading": _num(-2 * math.pi, 2 * math.pi, "rad")}
SERVO_SPECS = {
    "model": Spec(str, choices=tuple(SERVO_MODELS)),
    "supply_voltage": _num(4.0, 8.4, "V"),
    "max_speed": _num(0, 50, "rad/s", open_lo=True),
    "time_constant": _num(0, 1, "s"),
}
CAL_SPECS = {
    "center_us": _num(500, 2500, "us"),
    "us_per_rad": _num(0, 5000, "us/rad", open_lo=True),
    "min_us": _num(100, 3000, "us"),
    "max_us": _num(100, 3000, "us"),
    "direction": Spec(int, choices=(1, -1)),
    "offset_us": _num(-500, 500, "us"),
}
WAVE_SPECS = {
    "motors": _int(1, 199),
    "periods": _num(0, 10, "periods on the body", open_lo=True),
    "frequency": _num(0, 20, "Hz", open_lo=True),
    "amplitude": _num(0, math.pi / 2, "rad"),
    "ramp_cycles": _num(0, 100, "cycles"),
}
MEDIUM_SPECS = {"model": Spec(str, choices=("rft", "dem")), "preset": Spec(str)}
CAMERA_SPECS = {"fps": _num(0, 10000, "frames/s", open_lo=True)}

#: Optional keys of each section that some component reads, with their check (None: the
#: component that reads the key checks it, naming it, e.g. ``sim.fine_segments`` in
#: sim_node/model.py). A key in no list and not an annotation is refused.
OPTIONAL_KEYS: dict[str, dict[str, Spec | None]] = {
    "robot": {"marker_diameter": _num(0, 1, "m (the simulated marker balls)", open_lo=True),
              "mast_diameter": _num(0, 1, "m (the simulated masts)", open_lo=True)},
    "servo": {"counters": None,        # servo_bridge/cd4017.py: CD4017 counters on the board
              "gap_us": None},         # servo_bridge/cd4017.py: gap between pulses (us)
    "servo.calibration": {},
    "camera": {"height": _num(0, 20, "m (simulated camera above the surface)", open_lo=True)},
    "medium": {"bed": Spec(str)},      # sim_node/dem/swim.py: prepared DEM bed (.npz)
    "sim": {"fine_segments": None},    # sim_node/model.py: the fine RFT body
    "dem": {"params": None,            # sim_node/dem/swim.py: contact constants of the run
            "bed": Spec(str), "prepare": Spec(bool)},
    # written by `sandswim sim-run` into the recorded config: how the run was simulated
    "sim_run": {"physics": None, "effects": None},
}
#: Required sections (defaults merged in) and optional ones (checked by :data:`OPTIONAL_KEYS`).
SECTIONS = ("robot", "servo", "wave", "medium", "camera")
OPTIONAL_SECTIONS = ("sim", "dem", "sim_run")


def available_presets() -> list[str]:
    """Names of the medium presets shipped in sandswim_core/presets."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def load_preset(name: str) -> dict:
    """The medium preset ``name`` as a mapping (coefficients with units in the file's comments)."""
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(
            f"medium.preset = {name!r}: unknown preset; available: {', '.join(available_presets())}")
    return yaml.safe_load(path.read_text())


def _calibration(key: str, raw: Any, n_joints: int) -> tuple[Calibration, ...]:
    def one(k: str, m: Any) -> Calibration:
        if not isinstance(m, Mapping):
            raise ConfigError(f"{k} = {m!r}: must be a mapping with center_us, us_per_rad, min_us, max_us")
        m = {"direction": 1, "offset_us": 0.0, **m}
        cal = _section(Calibration, k, m, CAL_SPECS)
        if cal.min_us >= cal.max_us:
            raise ConfigError(f"{k}.min_us = {cal.min_us:g}: must be below max_us = {cal.max_us:g}")
        if not cal.min_us <= cal.center_us + cal.offset_us <= cal.max_us:
            raise ConfigError(f"{k}.center_us = {cal.center_us:g} (+ offset_us {cal.offset_us:g}): "
                              f"must lie in [min_us, max_us] = [{cal.min_us:g}, {cal.max_us:g}]")
        return cal

    if isinstance(raw, list):
        if len(raw) != n_joints:
            raise ConfigError(f"{key} has {len(raw)} entries: a per-joint list needs one map per "
                              f"joint, {n_joints} for wave.motors = {n_joints}")
        return tuple(one(f"{key}[{i}]", m) for i, m in enumerate(raw))
    return tuple([one(key, raw)] * n_joints)


def _deep_merge(base: dict, over: Mapping) -> dict:
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            _deep_merge(base[k], v)
        else:
            base[k] = copy.deepcopy(v)
    return base


def default_mapping() -> dict:
    """The embedded default configuration as a plain mapping."""
    return yaml.safe_load(DEFAULT_CONFIG_YAML)


def from_mapping(raw: Any, merge_defaults: bool = True) -> RunConfig:
    """Validate a mapping (e.g. parsed YAML) into a :class:`RunConfig`.

    With ``merge_defaults`` the mapping overrides the embedded default key by key, so a file may
    give only what differs (``wave: {frequency: 0.5}``).
    """
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"run configuration must be a YAML mapping of sections, got {type(raw).__name__}")
    merged = _deep_merge(default_mapping(), raw) if merge_defaults else copy.deepcopy(dict(raw))
    for sec in ("robot", "servo", "wave", "medium", "camera"):
        if sec not in merged:
            raise ConfigError(f"section {sec!r} is missing")

    robot = _section(Robot, "robot", merged["robot"], ROBOT_SPECS,
                     start=lambda k, v: _section(Start, k, v, START_SPECS))
    wave = _section(Wave, "wave", merged["wave"], WAVE_SPECS)
    servo = _section(Servo, "servo", merged["servo"], SERVO_SPECS,
                     calibration=lambda k, v: _calibration(k, v, wave.motors))
    medium = _section(Medium, "medium", merged["medium"], MEDIUM_SPECS)
    camera = _section(Camera, "camera", merged["camera"], CAMERA_SPECS)

    if wave.motors != robot.segments - 1:
        raise ConfigError(f"wave.motors = {wave.motors}: must be robot.segments - 1 = "
                          f"{robot.segments - 1} (one joint between each pair of segments)")
    load_preset(medium.preset)  # raises a ConfigError naming the key if unknown
    extra = {k: v for k, v in merged.items() if k not in SECTIONS}
    for sec, value in extra.items():
        if sec in OPTIONAL_SECTIONS:
            _optional_section(sec, value)
        else:
            check_annotation("", sec, list(SECTIONS + OPTIONAL_SECTIONS))
    return RunConfig(robot, servo, wave, medium, camera, extra=extra, raw=merged)


def _optional_section(name: str, raw: Any) -> None:
    """Check the keys (and those with a Spec, the values) of an optional section."""
    if raw is None:
        return
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{name} = {raw!r}: must be a mapping of keys to values")
    known = OPTIONAL_KEYS[name]
    for k, v in raw.items():
        if k in known:
            if known[k] is not None:
                known[k].check(f"{name}.{k}", v)
        else:
            check_annotation(name, k, sorted(known))


def parse_yaml(text: str, source: str = "<string>") -> RunConfig:
    """Parse and validate YAML text; a syntax error becomes a one-line ConfigError."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: malformed YAML{where}: {problem}") from None
    return from_mapping(raw)


def load_config(path: str | Path | None = None) -> RunConfig:
    """Load and validate a run configuration file; ``None`` gives the embedded default."""
    if path is None:
        return from_mapping({})
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read run configuration {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a YAML text file (byte {exc.start} is not UTF-8 text)") from None
    return parse_yaml(text, source=str(p))


def default_config() -> RunConfig:
    """The embedded default run configuration (the seed's robot)."""
    return from_mapping({})
