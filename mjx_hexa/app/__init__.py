"""The user-facing layer of mjx-hexa: the CLI, configs, learn runs, run reports, the gains export.

The names below are loaded on first use, so that importing the CLI does not import MuJoCo before it
has checked MUJOCO_GL (`cli.load_mujoco`)."""

from mjx_hexa.lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, dict(
    export=("FORMATS", "export_gains", "gains_document", "load_gains", "physical_gains"),
    report=("REPORT_NAME", "LiveReport", "StudyProgress", "render_report", "write_report"),
    rundir=("LearnRun", "NotARunError", "Study", "read_run"),
))
