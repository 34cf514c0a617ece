"""The entry points' persistent compilation cache: JAX_COMPILATION_CACHE_DIR wins, "" turns it off,
unset means the user cache folder; library imports never touch it (tests/test_layers.py). And the
CPU code-generation flag the entry points add to XLA_FLAGS."""

import os

import jax
import pytest

from mjx_hexa.app import compile_cache


@pytest.fixture
def restore_cache_dir():
    before = jax.config.jax_compilation_cache_dir
    yield
    jax.config.update("jax_compilation_cache_dir", before)


@pytest.fixture(autouse=True)
def restore_enabled():
    """`enable` records its folder for `program_store` and sets JAX's minimum compile time of a
    cached program: each test here starts as a process whose entry point has not enabled it."""
    enabled, min_s = compile_cache._ENABLED[0], jax.config.jax_persistent_cache_min_compile_time_secs
    compile_cache._ENABLED[0] = None
    yield
    compile_cache._ENABLED[0] = enabled
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_s)


def test_the_program_store_lives_in_the_cache_folder_and_only_once_enabled(monkeypatch, tmp_path,
                                                                           restore_cache_dir):
    assert compile_cache.program_store() is None  # library use: no entry point enabled anything
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path))
    compile_cache.enable()
    assert compile_cache.program_store().folder == str(tmp_path / "programs")
    assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0  # small programs are kept too
    monkeypatch.setenv(compile_cache.PROGRAMS_ENV, "0")
    assert compile_cache.program_store() is None  # the store alone turned off
    monkeypatch.delenv(compile_cache.PROGRAMS_ENV)
    monkeypatch.setenv(compile_cache.ENV, "")
    compile_cache.enable()
    assert compile_cache.program_store() is None  # "" turns both off


def test_unset_means_the_user_cache_folder(monkeypatch, tmp_path, restore_cache_dir):
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.enable() == str(tmp_path / "mjx-hexa" / "xla")
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "mjx-hexa" / "xla")


def test_the_environment_wins_and_empty_turns_it_off(monkeypatch, tmp_path, restore_cache_dir):
    before = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "mine"))
    assert compile_cache.enable() == str(tmp_path / "mine")  # JAX reads the variable itself
    monkeypatch.setenv(compile_cache.ENV, "")
    assert compile_cache.enable() is None
    assert jax.config.jax_compilation_cache_dir == before  # neither call changed the config


def test_the_cpu_flag_is_added_once_and_a_users_setting_wins(monkeypatch, tmp_path):
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path))
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    compile_cache.enable()
    compile_cache.enable()
    assert os.environ["XLA_FLAGS"] == ("--xla_force_host_platform_device_count=2 "
                                       "--xla_cpu_use_fusion_emitters=false")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    compile_cache.enable()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"
    monkeypatch.setenv("XLA_FLAGS", "-xla_cpu_use_fusion_emitters=true --xla_dump_to=/tmp/xla_cpu_use_fusion_emitters")
    assert not compile_cache.add_cpu_flag()  # one dash also names it; a path that only contains it does not
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/xla_cpu_use_fusion_emitters")
    assert compile_cache.add_cpu_flag()
    monkeypatch.delenv("XLA_FLAGS")
    compile_cache.enable()
    assert os.environ["XLA_FLAGS"] == compile_cache.CPU_FLAG


def test_the_gpu_flag_only_where_asked_and_for_a_known_jaxlib(monkeypatch, tmp_path):
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path))
    monkeypatch.setenv("XLA_FLAGS", "")
    compile_cache.enable()
    assert compile_cache.GPU_FLAG not in os.environ["XLA_FLAGS"]
    compile_cache.enable(gpu_fusion_autotuner=False)
    compile_cache.enable(gpu_fusion_autotuner=False)
    assert os.environ["XLA_FLAGS"].split().count(compile_cache.GPU_FLAG) == 1
    monkeypatch.delenv("XLA_FLAGS")
    assert not compile_cache.add_gpu_flag("0.12.0") and "XLA_FLAGS" not in os.environ
    assert compile_cache.add_gpu_flag("0.11.2")


def test_the_cpu_flag_is_left_out_for_an_untested_jaxlib(monkeypatch):
    """XLA aborts on a flag it does not know: outside CPU_FLAG_JAXLIB nothing is added."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    for version in ("0.11.2", "1.0.0", "0.9.0"):
        assert not compile_cache.add_cpu_flag(version)
        assert "XLA_FLAGS" not in os.environ
    assert compile_cache.add_cpu_flag("0.10.2.dev20261201")
    assert os.environ["XLA_FLAGS"] == compile_cache.CPU_FLAG


# Each entry point's `enable` must run before its first JAX computation, or XLA has read
# XLA_FLAGS already and the flag does nothing. A fresh process records, at each call, whether a
# backend exists yet, then stops the entry point there.
_BEFORE_FIRST_COMPUTATION = """
import sys
from jax._src import xla_bridge
from mjx_hexa.app import compile_cache

def spy(**kwargs):
    print("initialised" if xla_bridge.backends_are_initialized() else "fresh", flush=True)
    raise SystemExit(0)

compile_cache.enable = spy
from mjx_hexa.app import cli, demo
from experiments.hexarotor import run as hexarotor
from experiments.random_functions import run as random_functions
for main, argv in ((cli.main, ["learn", "-c", "mjx_hexa/configs/tiny.toml", "-q"]),
                   (demo.main, []),
                   (hexarotor.main, ["--config", "tests/data/hexarotor_tiny.toml"]),
                   (random_functions.main, ["--config", "experiments/random_functions/small.toml"])):
    try:
        main(argv)
    except SystemExit:
        pass
"""


def test_every_entry_point_adds_the_flag_before_its_first_computation():
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=root)
    p = subprocess.run([sys.executable, "-c", _BEFORE_FIRST_COMPUTATION], env=env, cwd=root,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    seen = [w for w in p.stdout.split() if w in ("fresh", "initialised")]  # (MJX prints a warp note)
    assert seen == ["fresh"] * 4, p.stdout + p.stderr[-2000:]
