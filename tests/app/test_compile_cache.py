"""The entry points' persistent compilation cache: JAX_COMPILATION_CACHE_DIR wins, "" turns it off,
unset means the user cache folder; library imports never touch it (tests/test_layers.py)."""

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
