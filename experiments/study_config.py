"""The studies' configs: a frozen dataclass read from a flat TOML file whose keys are the study's own
fields (each checked by its annotation and `setting` limits) and BO settings (`gp_jax.BOConfig`
fields but those the study sets itself, with BOConfig's defaults and validation)."""

from __future__ import annotations

import dataclasses
import os
import tomllib

from gp_jax import bo
from gp_jax.validation import FieldError

_CHECKED_KINDS = ("int", "float", "str", "bool", "tuple")  # what `bo.check_type` reads


def _read_toml(path, seen=()) -> dict:
    """A config file's keys, its `base` file's under them (`StudyConfig.load`); a base that is
    missing, not a string, or a cycle is refused, naming the file and the field."""
    real = os.path.realpath(path)
    if real in seen:
        chain = " -> ".join([*seen, real])
        raise ValueError(f"config {path}: base: the files name each other in a cycle ({chain})")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"config {path}: malformed TOML: {e}") from None
    except UnicodeDecodeError:
        raise ValueError(f"config {path}: malformed TOML: not UTF-8 text") from None
    if "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str) or not base:
        raise ValueError(f"config {path}: base: must be the path of another config file, got {base!r}")
    base_path = os.path.join(os.path.dirname(path), base)
    if not os.path.isfile(base_path):
        raise ValueError(f"config {path}: base: no file {base_path}")
    return _read_toml(base_path, (*seen, real)) | data


def fail(field: str, reason: str):
    """The error of a bad value: `config.<field>: <reason>`."""
    raise ValueError(f"config.{field}: {reason}")


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Base of a study's config. A subclass lists its fields (`gp_jax.bo.setting` for their limits), sets
    BO_SET_BY_STUDY (the BOConfig fields it fills in per method or cell) and puts the checks that
    join fields in `check`. Bad values raise ValueError naming the field (`config.<field>: ...`)."""

    BO_SET_BY_STUDY = ("dims",)
    # BO settings: every BOConfig field but BO_SET_BY_STUDY (BOConfig's defaults where not given).
    bo: dict = dataclasses.field(default_factory=dict, kw_only=True)

    def __post_init__(self):
        try:
            object.__setattr__(self, "bo", bo.check_settings(self.bo, self.BO_SET_BY_STUDY))
            for f in dataclasses.fields(self):
                if f.type.removesuffix(" | None").split("[")[0] in _CHECKED_KINDS:
                    object.__setattr__(self, f.name, bo.check_type(f.name, getattr(self, f.name), f.type,
                                                                   **f.metadata))
        except FieldError as e:
            fail(e.field, e.reason)
        self.check()

    def check(self):
        """Checks that join several fields (a subclass's)."""

    @property
    def budget(self) -> int:
        return self.bo["budget"]

    @classmethod
    def from_dict(cls, data: dict):
        """The config of flat keys (the study's fields and BO settings; a dataclass field is a table)."""
        own = {f.name: f for f in dataclasses.fields(cls) if f.name != "bo"}
        bo_keys = bo.settings(cls.BO_SET_BY_STUDY)
        for k in data:
            if k not in own and k not in bo_keys:
                hint = " (set by the study itself)" if k in cls.BO_SET_BY_STUDY else ""
                fail(k, f"unknown field{hint}; allowed: {sorted(own)} and the BO settings {sorted(bo_keys)}")
        kw = {k: v for k, v in data.items() if k in own}
        for k, f in own.items():
            if k not in kw and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                fail(k, "required")
            if dataclasses.is_dataclass(f.default) and isinstance(kw.get(k), dict):
                known = sorted(g.name for g in dataclasses.fields(f.default))
                for sub in kw[k]:
                    if sub not in known:
                        fail(f"{k}.{sub}", f"unknown field; allowed: {known}")
                kw[k] = type(f.default)(**kw[k])
        return cls(bo={k: v for k, v in data.items() if k in bo_keys}, **kw)

    @classmethod
    def load(cls, path=None, overrides: dict | None = None):
        """Read a TOML file (None: no file), apply overrides (None values leave a key as it is), validate.
        A file's `base = "other.toml"` (a path relative to the file) reads that file first: the
        file's own keys then replace the base's, so that a variant of a study names only what it
        changes. A key replaces the base's whole value: a table such as safe_delta_by_space is
        not merged key by key."""
        data = _read_toml(path) if path else {}
        data.update({k: v for k, v in (overrides or {}).items() if v is not None})
        return cls.from_dict(data)

    def to_dict(self) -> dict:
        """Flat, as in the TOML file: the study's fields and the BO settings side by side."""
        d = dataclasses.asdict(self)
        return {k: v for k, v in d.items() if k != "bo"} | d["bo"]
