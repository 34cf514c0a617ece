"""The user-facing layer of mjx-hexa: the CLI, configs, learn runs, run reports, the gains export.

The names below are loaded on first use, so that importing the CLI does not import MuJoCo before it
has checked MUJOCO_GL (`cli.load_mujoco`)."""

import importlib

_NAMES = dict(
    export=("FORMATS", "export_gains", "gains_document", "load_gains", "physical_gains"),
    report=("REPORT_NAME", "LiveReport", "StudyProgress", "render_report", "write_report"),
    rundir=("LearnRun", "NotARunError", "Study", "read_run"),
)
_WHERE = {name: module for module, names in _NAMES.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
