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
    monkeypatch.delenv("XLA_FLAGS")
    compile_cache.enable()
    assert os.environ["XLA_FLAGS"] == compile_cache.CPU_FLAG
