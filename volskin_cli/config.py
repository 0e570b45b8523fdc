"""Settings: presets and TOML configs merged into one frozen :class:`Settings`.

Order of precedence, lowest first: built-in defaults, the ``default`` preset, ``--preset NAME``
(a file in ``configs/``), ``--config FILE.toml``, command-line flags. Unknown keys and bad
values are errors naming the key and the file.

A config may hold ``[correction]``, ``[gamma]``, ``[regions]``, ``[input]`` tables and any number
of ``[[joints]]`` rules::

    [[joints]]
    match = "*Head*"      # fnmatch on the joint path or its last component
    pin = true            # γ = 0: never moves  (or: exclude = true, merge_into = "Spine",
                          #  gamma = { uniform = 1, joint = 0, bulge = 0 })
"""

from __future__ import annotations

import fnmatch
import math
import re
import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from .errors import ConfigError
from .model import DUAL_QUATERNION, HYBRID, LINEAR
from .options import (
    CONSTRAINTS,
    DEFAULT_MIX,
    DIRECTIONS,
    HOLDS,
    METRICS,
    NORMALS,
    SKINNING,
    GammaMix,
    JointOverride,
    RegionOptions,
    SolveOptions,
)

METHODS = ("none", "local", "global")
FLOAT32_NOISE = 1e-7  # relative volume change an ulp-level float32 rounding can cause


@dataclass(frozen=True)
class JointRule:
    """One ``[[joints]]`` entry: settings for every joint whose name matches ``match``."""

    match: str
    pin: bool = False
    exclude: bool = False
    merge_into: str | None = None
    gamma: GammaMix | None = None
    origin: str = ""  # the config that set it, for errors

    def matches(self, joint: str) -> bool:
        return fnmatch.fnmatchcase(joint, self.match) or fnmatch.fnmatchcase(
            joint.rsplit("/", 1)[-1], self.match)


@dataclass(frozen=True)
class Settings:
    """Every choice of the correction, as configs and flags set it."""

    method: str = "local"
    skinning: str = "auto"
    normals: str = "follow"
    hold: str = "shells"
    direction: str = "normal"
    metric: str = "area"
    smoothing: int = 0
    gamma: GammaMix = DEFAULT_MIX
    min_region_faces: int = 8
    weld_tolerance: float = 1e-6
    constraints: str = "zones"
    joints: tuple[JointRule, ...] = ()
    fps: float = 24.0
    weights: str = "normalize"

    def __post_init__(self) -> None:
        """The checks a config gets, for callers of the Python API: the same messages."""
        for key, expected in _FIELDS.items():
            _check(getattr(self, key), expected, key, "Settings")
        if not self.fps > 0:
            raise ConfigError("Settings", f"fps = {self.fps!r}: must be positive")
        if not isinstance(self.gamma, GammaMix):
            raise ConfigError("Settings", f"gamma = {self.gamma!r}: expected a GammaMix")
        if not all(isinstance(rule, JointRule) for rule in self.joints):
            raise ConfigError("Settings", "joints: expected JointRule entries")

    def solve_options(self) -> SolveOptions:
        """Frames within float32 noise of their rest volumes (as the rest pose is after float32
        skinning) are left exactly as skinned; all others are solved to 1e-12."""
        return SolveOptions(direction=self.direction,
                            scope="global" if self.method == "global" else "local",
                            metric=self.metric, smoothing=self.smoothing, hold=self.hold,
                            skip_below=FLOAT32_NOISE)

    def region_options(self, joint_names: tuple[str, ...]) -> RegionOptions:
        """Region options for one mesh: rules resolved against its joint names (last wins)."""
        overrides: dict[str, JointOverride] = {}
        for name in joint_names:
            for rule in self.joints:
                if rule.matches(name):
                    current = overrides.get(name, JointOverride())
                    overrides[name] = JointOverride(
                        mix=rule.gamma or current.mix, pin=rule.pin or current.pin,
                        exclude=rule.exclude or current.exclude,
                        merge_into=self._resolve(rule, joint_names) or current.merge_into)
        return RegionOptions(mix=self.gamma, min_region_faces=self.min_region_faces,
                             weld_tolerance=self.weld_tolerance, overrides=overrides,
                             constraints=self.constraints)

    def skinning_method(self, prim_method: str) -> str:
        """The kernel under the correction (or the plain bake) for a prim skinned by
        ``prim_method``: ``auto`` corrects on top of the hybrid kernel, dual quaternions where
        a limb twists (linear blending pinches it to a line that no volume correction along the
        normals can reopen) and linear where it bends, and leaves plain bakes as the prim
        asks."""
        choice = self.skinning
        if choice == "auto":
            choice = "input" if self.method == "none" else "hybrid"
        return {"input": prim_method, "lbs": LINEAR, "dqs": DUAL_QUATERNION,
                "hybrid": HYBRID}[choice]

    def unmatched_rules(self, joint_names: list[tuple[str, ...]]) -> list[str]:
        """Warnings for ``[[joints]]`` rules whose pattern names no joint of any mesh, so a
        typo in a config does not pass unnoticed."""
        return [f"{rule.origin}: [[joints]] match = {rule.match!r} matches no joint of any "
                "mesh; the rule does nothing"
                for rule in self.joints
                if not any(rule.matches(name) for names in joint_names for name in names)]

    @staticmethod
    def _resolve(rule: JointRule, joint_names: tuple[str, ...]) -> str | None:
        """The joint ``rule.merge_into`` names; a pattern that names none is an error."""
        if rule.merge_into is None:
            return None
        found = [n for n in joint_names if JointRule(rule.merge_into).matches(n)]
        if not found:
            raise ConfigError(rule.origin, f"merge_into = {rule.merge_into!r} (for "
                                           f"{rule.match!r}) names no joint of the mesh")
        return found[0]

    def describe(self) -> dict:
        return asdict(self)


_SCHEMA = {
    "correction": {"method": METHODS, "skinning": SKINNING, "normals": NORMALS, "hold": HOLDS,
                   "direction": DIRECTIONS, "metric": METRICS, "smoothing": int},
    "gamma": {"uniform": float, "joint": float, "bulge": float},
    "regions": {"min_region_faces": int, "weld_tolerance": float,
                "constraints": CONSTRAINTS},
    "input": {"fps": float, "weights": ("normalize", "keep")},
}
# Every scalar Settings field and what it must be (``_check``'s expected values).
_FIELDS = {**_SCHEMA["correction"], **_SCHEMA["input"], **_SCHEMA["regions"]}
_JOINT_KEYS = {"match": str, "pin": bool, "exclude": bool, "merge_into": str, "gamma": dict}


def preset_names() -> list[str]:
    return sorted(p.name[:-5] for p in _presets().iterdir() if p.name.endswith(".toml"))


def _presets() -> Path:
    """Presets ship inside the package when installed, and live in ``configs/`` in a checkout."""
    installed = Path(__file__).resolve().parent / "configs"
    return installed if installed.is_dir() else Path(__file__).resolve().parents[1] / "configs"


def _check(value, expected, key: str, source: str):
    if isinstance(expected, tuple):
        if value not in expected:
            raise ConfigError(source, f"{key} = {value!r}: expected one of {', '.join(expected)}")
        return value
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if expected is int and isinstance(value, bool) or not isinstance(value, expected):
        raise ConfigError(source, f"{key} = {value!r}: expected {expected.__name__}")
    if expected in (int, float) and not (math.isfinite(value) and value >= 0):
        raise ConfigError(source, f"{key} = {value!r}: must be finite and not negative")
    return value


def _gamma(table: dict, key: str, source: str, base: GammaMix | None = None) -> GammaMix:
    """A mix from a TOML table; keys it leaves out keep ``base``'s value (or 0 without one)."""
    if not isinstance(table, dict):
        raise ConfigError(source, f"{key} must be a table of uniform, joint, bulge")
    values = asdict(base) if base else dict.fromkeys(_SCHEMA["gamma"], 0.0)
    for name, value in table.items():
        if name not in _SCHEMA["gamma"]:
            raise ConfigError(source, f"unknown key {key}.{name}")
        values[name] = _check(value, float, f"{key}.{name}", source)
    try:
        return GammaMix(**values)
    except (TypeError, ValueError):
        raise ConfigError(source, f"{key}: weights must be non-negative with a positive sum "
                                  f"(uniform, joint, bulge)") from None


def apply_toml(settings: Settings, data: dict, source: str) -> Settings:
    """``settings`` updated by one parsed TOML document; ``source`` names it in errors."""
    changes: dict = {}
    for section, table in data.items():
        if section == "joints":
            changes["joints"] = settings.joints + tuple(_joint_rules(table, source))
            continue
        if section not in _SCHEMA or not isinstance(table, dict):
            raise ConfigError(source, f"unknown key {section}")
        if section == "gamma":
            changes["gamma"] = _gamma(table, "gamma", source, settings.gamma)
            continue
        for key, value in table.items():
            if key not in _SCHEMA[section]:
                raise ConfigError(source, f"unknown key {section}.{key}")
            changes[key] = _check(value, _SCHEMA[section][key], f"{section}.{key}", source)
    if changes.get("fps", 1.0) <= 0:
        raise ConfigError(source, "input.fps must be positive")
    return replace(settings, **changes)


def _joint_rules(entries, source: str) -> list[JointRule]:
    if not isinstance(entries, list):
        raise ConfigError(source, "joints must be an array of tables ([[joints]])")
    rules = []
    for number, entry in enumerate(entries, 1):
        key = f"joints[{number}]"
        if not isinstance(entry, dict) or "match" not in entry:
            raise ConfigError(source, f"{key}: needs a match pattern")
        for name, value in entry.items():
            if name not in _JOINT_KEYS:
                raise ConfigError(source, f"unknown key {key}.{name}")
            if name != "gamma":
                _check(value, _JOINT_KEYS[name], f"{key}.{name}", source)
        gamma = entry.get("gamma")
        rules.append(JointRule(
            match=entry["match"], pin=entry.get("pin", False),
            exclude=entry.get("exclude", False), merge_into=entry.get("merge_into"),
            gamma=None if gamma is None else _gamma(gamma, f"{key}.gamma", source),
            origin=source))
    return rules


def _load(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(source, f"not valid TOML ({error})") from None


def load_settings(*, preset: str | None = None, config: str | Path | None = None) -> Settings:
    """Defaults, then the default preset, then ``preset``, then the ``config`` file."""
    settings = Settings()
    names = ["default"] + ([preset] if preset and preset != "default" else [])
    for name in names:
        resource = _presets() / f"{name}.toml"
        if not re.fullmatch(r"[\w-]+", name) or not resource.is_file():
            raise ConfigError(f"--preset {name}",
                              f"no such preset (available: {', '.join(preset_names())})")
        settings = apply_toml(settings, _load(resource.read_text(), f"preset {name}"),
                              f"preset {name}")
    if config is not None:
        config = Path(config)
        if not config.is_file():
            raise ConfigError(config, "no such config file")
        settings = apply_toml(settings, _load(config.read_text(), str(config)), str(config))
    return settings

