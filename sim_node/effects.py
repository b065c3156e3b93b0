"""Physics effects (CONTRACT §8) the simulator can switch on, alone or together.

Each effect is a name and a few named parameters with units and ranges::

    servo_speed_limit  max_speed  rad/s  joints slower than the datasheet under load
    command_latency    delay      s      commands act late (transport, servo processing)
    backlash           width      rad    total dead band in every joint's gear train
    joint_offset       joint, offset     one servo's neutral is off (joint 1..N, offset rad)
    tether_drag        force      N      constant pull on the tail segment towards -x
    friction_scale     scale      -      body-particle friction term C_F times this factor
    camera_scale       scale      -      tracked positions scaled about the camera's ground point
                                         (measurement side, not physics)
    torque_limit       max_torque N m    servo stall torque: a joint stops where the load exceeds it

Build them in code with :func:`effect` (``effect("backlash", width=0.05)``) or parse the command
line form with :func:`parse_effects` (``"servo_speed_limit=4.6,joint_offset.joint=3,
joint_offset.offset=0.1"``: ``NAME=VALUE`` sets the effect's main parameter, ``NAME.PARAM=VALUE``
any parameter). Unknown names or parameters, missing required parameters and out-of-range values
raise :class:`EffectError` with one clear line. :func:`apply_effects` turns a list into the
parameters the simulator uses (:class:`EffectSet`), so several effects compose.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

from sandswim_core.errors import UserError


class EffectError(UserError, ValueError):
    """An effect name, parameter or value is not accepted."""


@dataclass(frozen=True)
class Param:
    """One effect parameter: unit, inclusive range, default (None = required), integer?"""

    unit: str
    lo: float
    hi: float
    default: float | None = None
    integer: bool = False
    doc: str = ""


@dataclass(frozen=True)
class EffectSpec:
    name: str
    params: dict[str, Param]
    main: str               # the parameter ``NAME=VALUE`` sets
    doc: str


#: Camera ground point used by ``camera_scale`` when none is given: above the container centre
#: (container 1.10 x 0.36 m, CONTRACT §2).
CAMERA_GROUND_POINT = (0.55, 0.18)

EFFECTS: dict[str, EffectSpec] = {s.name: s for s in [
    EffectSpec("servo_speed_limit", {"max_speed": Param("rad/s", 0.05, 50.0)}, "max_speed",
               "servo speed limit max_speed (rad/s) replaces servo.max_speed"),
    EffectSpec("command_latency", {"delay": Param("s", 0.0, 1.0)}, "delay",
               "every command takes effect delay (s) after it was sent"),
    EffectSpec("backlash", {"width": Param("rad", 0.0, 0.5)}, "width",
               "total dead band width (rad) between each servo and its joint"),
    EffectSpec("joint_offset", {"joint": Param("", 1, 199, None, integer=True,
                                               doc="joint number 1..N, head to tail"),
                                "offset": Param("rad", -0.5, 0.5)}, "offset",
               "servo `joint` (1..N) holds its neutral offset (rad) off"),
    EffectSpec("tether_drag", {"force": Param("N", 0.0, 5.0)}, "force",
               "constant pull force (N) on the tail segment towards -x"),
    EffectSpec("friction_scale", {"scale": Param("", 0.0, 10.0)}, "scale",
               "body-particle friction coefficient C_F multiplied by scale"),
    EffectSpec("camera_scale", {"scale": Param("", 0.5, 2.0),
                                "center_x": Param("m", -10.0, 10.0, CAMERA_GROUND_POINT[0]),
                                "center_y": Param("m", -10.0, 10.0, CAMERA_GROUND_POINT[1])},
               "scale", "tracked marker positions scaled by scale about (center_x, center_y) m"),
    EffectSpec("torque_limit", {"max_torque": Param("N m", 0.001, 100.0)}, "max_torque",
               "servo torque limit (N m): a joint yields where the medium needs more"),
]}

# --------------------------------------------------------------------------------------------
# Generic correction terms for the diagnosis' discovery (sim2real.discovery; issue 15). Not
# CONTRACT §8 effects: general one-joint, time-varying and external-load terms the diagnosis
# fits when no library effect explains a mismatch. Kept in this separate block so that they
# move into the per-effect registry (one class per effect) as a unit.
# --------------------------------------------------------------------------------------------
DISCOVERY_EFFECTS: dict[str, EffectSpec] = {s.name: s for s in [
    EffectSpec("joint_gain", {"joint": Param("", 1, 199, None, integer=True,
                                             doc="joint number 1..N, head to tail"),
                              "gain": Param("", 0.0, 3.0)}, "gain",
               "servo `joint` (1..N) turns gain times the commanded angle (about its neutral)"),
    EffectSpec("joint_lag", {"joint": Param("", 1, 199, None, integer=True,
                                            doc="joint number 1..N, head to tail"),
                             "delay": Param("s", 0.0, 0.5)}, "delay",
               "servo `joint` (1..N) acts on its commands delay (s) late"),
    EffectSpec("body_force", {"fx": Param("N", -5.0, 5.0, 0.0), "fy": Param("N", -5.0, 5.0, 0.0)},
               "fy", "constant external force (fx, fy) N in the container frame on the tail "
               "segment (where the tether acts)"),
    EffectSpec("friction_drift", {"rate": Param("1/s", -0.5, 2.0)}, "rate",
               "body-particle friction C_F times (1 + rate t): the medium changes during a run"),
    EffectSpec("speed_drift", {"rate": Param("1/s", -0.25, 1.0)}, "rate",
               "servo speed limit times (1 + rate t): the servos slow (or recover) during a run"),
]}
EFFECTS.update(DISCOVERY_EFFECTS)
#: Simulator step (s) between updates of a drifting parameter.
DRIFT_CHUNK_S = 0.05


@dataclass(frozen=True)
class Effect:
    """One effect with all its parameters filled in (validated by :func:`effect`)."""

    name: str
    params: Mapping[str, float] = field(default_factory=dict)

    def __str__(self) -> str:
        return self.name + "(" + ", ".join(f"{k}={v:g}" for k, v in self.params.items()) + ")"

    def to_dict(self) -> dict:
        return {"effect": self.name, "parameters": dict(self.params)}


def describe_effects() -> str:
    """A help text listing every effect with its parameters, units and ranges."""
    lines = []
    for s in EFFECTS.values():
        ps = ", ".join(f"{k} [{p.lo:g}, {p.hi:g}]{' ' + p.unit if p.unit else ''}"
                       + ("" if p.default is None else f" (default {p.default:g})")
                       for k, p in s.params.items())
        lines.append(f"  {s.name}: {ps} -- {s.doc}")
    return "\n".join(lines)


def _unknown_effect(name: str) -> EffectError:
    return EffectError(f"unknown effect {name!r}; known effects: {', '.join(EFFECTS)}")


def effect(name: str, **params: float) -> Effect:
    """A validated effect, e.g. ``effect("joint_offset", joint=3, offset=0.1)``."""
    spec = EFFECTS.get(name)
    if spec is None:
        raise _unknown_effect(name)
    out: dict[str, float] = {}
    for key in params:
        if key not in spec.params:
            raise EffectError(f"effect {name}: unknown parameter {key!r}; "
                              f"parameters: {', '.join(spec.params)}")
    for key, p in spec.params.items():
        if key not in params:
            if p.default is None:
                raise EffectError(f"effect {name}: parameter {key} is required "
                                  f"({p.unit or 'number'} in [{p.lo:g}, {p.hi:g}])")
            out[key] = float(p.default)
            continue
        v = params[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise EffectError(f"effect {name}: {key} = {v!r} must be a finite number")
        if p.integer and float(v) != int(v):
            raise EffectError(f"effect {name}: {key} = {v!r} must be an integer")
        if not p.lo <= v <= p.hi:
            raise EffectError(f"effect {name}: {key} = {v:g} must be in [{p.lo:g}, {p.hi:g}]"
                              f"{' ' + p.unit if p.unit else ''}")
        out[key] = int(v) if p.integer else float(v)
    return Effect(name, out)


def parse_effects(texts: str | Sequence[str] | None) -> list[Effect]:
    """Parse ``NAME=VALUE`` / ``NAME.PARAM=VALUE`` items (comma-separated; a list of such strings
    is joined) into validated effects, in first-mention order."""
    if texts is None:
        return []
    if isinstance(texts, str):
        texts = [texts]
    raw: dict[str, dict[str, float]] = {}
    for text in texts:
        for item in (t.strip() for t in text.split(",")):
            if not item:
                continue
            if "=" not in item:
                raise EffectError(f"effect {item!r}: expected NAME=VALUE or NAME.PARAM=VALUE "
                                  f"(e.g. servo_speed_limit=4.6)")
            key, _, val = item.partition("=")
            name, _, pname = key.strip().partition(".")
            spec = EFFECTS.get(name)
            if spec is None:
                raise _unknown_effect(name)
            pname = pname or spec.main
            if pname not in spec.params:
                raise EffectError(f"effect {name}: unknown parameter {pname!r}; "
                                  f"parameters: {', '.join(spec.params)}")
            try:
                value = float(val)
            except ValueError:
                raise EffectError(f"effect {name}: {pname} = {val.strip()!r} is not a number") from None
            params = raw.setdefault(name, {})
            if pname in params:
                raise EffectError(f"effect {name}: parameter {pname} given twice")
            params[pname] = value
    return [effect(name, **params) for name, params in raw.items()]


@dataclass(frozen=True)
class EffectSet:
    """What a list of effects does to the simulator (neutral values when none is active)."""

    max_speed: float | None = None          # rad/s, replaces servo.max_speed
    delay: float = 0.0                      # s
    backlash: float = 0.0                   # rad
    offsets: tuple[tuple[int, float], ...] = ()   # (joint 1..N, rad)
    tether: float = 0.0                     # N
    friction_scale: float = 1.0
    camera_scale: float = 1.0
    camera_center: tuple[float, float] = CAMERA_GROUND_POINT
    torque_limit: float = math.inf          # N m
    # generic correction terms (DISCOVERY_EFFECTS)
    gains: tuple[tuple[int, float], ...] = ()     # (joint 1..N, gain)
    lags: tuple[tuple[int, float], ...] = ()      # (joint 1..N, s)
    body_force: tuple[float, float] = (0.0, 0.0)  # N, container frame, at the tether point
    friction_drift: float = 0.0             # 1/s
    speed_drift: float = 0.0                # 1/s


def apply_effects(effects: Iterable[Effect] | None, n_joints: int) -> EffectSet:
    """Combine ``effects`` into an :class:`EffectSet`; each effect at most once (joint_offset
    once per joint); a joint number beyond ``n_joints`` is refused."""
    kw: dict = {}
    offsets: dict[int, float] = {}
    per_joint: dict[str, dict[int, float]] = {"joint_gain": {}, "joint_lag": {}}
    seen: set[str] = set()
    for e in effects or ():
        if not isinstance(e, Effect):
            raise EffectError(f"{e!r} is not an Effect (build one with sim_node.effects.effect)")
        p = e.params
        if e.name == "joint_offset":
            j = int(p["joint"])
            if j > n_joints:
                raise EffectError(f"effect joint_offset: joint = {j} but the robot has "
                                  f"{n_joints} joints (1..{n_joints})")
            if j in offsets:
                raise EffectError(f"effect joint_offset for joint {j} given twice")
            offsets[j] = float(p["offset"])
            continue
        if e.name in per_joint:
            j = int(p["joint"])
            if j > n_joints:
                raise EffectError(f"effect {e.name}: joint = {j} but the robot has "
                                  f"{n_joints} joints (1..{n_joints})")
            if j in per_joint[e.name]:
                raise EffectError(f"effect {e.name} for joint {j} given twice")
            per_joint[e.name][j] = float(p["gain" if e.name == "joint_gain" else "delay"])
            continue
        if e.name in seen:
            raise EffectError(f"effect {e.name} given twice")
        seen.add(e.name)
        if e.name == "servo_speed_limit":
            kw["max_speed"] = p["max_speed"]
        elif e.name == "command_latency":
            kw["delay"] = p["delay"]
        elif e.name == "backlash":
            kw["backlash"] = p["width"]
        elif e.name == "tether_drag":
            kw["tether"] = p["force"]
        elif e.name == "friction_scale":
            kw["friction_scale"] = p["scale"]
        elif e.name == "camera_scale":
            kw["camera_scale"] = p["scale"]
            kw["camera_center"] = (p["center_x"], p["center_y"])
        elif e.name == "torque_limit":
            kw["torque_limit"] = p["max_torque"]
        elif e.name == "body_force":
            kw["body_force"] = (float(p["fx"]), float(p["fy"]))
        elif e.name == "friction_drift":
            kw["friction_drift"] = p["rate"]
        elif e.name == "speed_drift":
            kw["speed_drift"] = p["rate"]
        else:  # pragma: no cover - EFFECTS and this table are kept in step by the tests
            raise _unknown_effect(e.name)
    return EffectSet(offsets=tuple(sorted(offsets.items())),
                     gains=tuple(sorted(per_joint["joint_gain"].items())),
                     lags=tuple(sorted(per_joint["joint_lag"].items())), **kw)
