"""Fixtures of the app tests: learn runs made with a stand-in objective (no MJX; the only compile is
gp_jax's ask/tell, shared by every run of the same BO config in this process), the committed example
runs, and headless Chromium."""

import os
import shutil
import subprocess

import pytest
from stand_in import bowl_for

from mjx_hexa.app import config as cfgm
from mjx_hexa.app import learn

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")
EXAMPLES = os.path.join(ROOT, "docs", "examples")
# One BO config for every stand-in run, so ask/tell compile once per session.
FAKE_LEARN = {"learn.budget": 12, "learn.n_init": 4}


def fake_config(out, **over):
    return cfgm.load(TINY, {"run.out": out, **FAKE_LEARN, **over})


@pytest.fixture(scope="session")
def fake_run(tmp_path_factory):
    """A finished stand-in learn run (12 evaluations, 2 gains, some failures)."""
    out = str(tmp_path_factory.mktemp("fake") / "run")
    cfg = fake_config(out)
    learn.learn(cfg, objective=bowl_for(cfg), show_progress="never", echo=None)
    return out


@pytest.fixture
def copy_of(tmp_path):
    """copy_of(dir) -> a fresh copy of a run folder to write reports into."""
    def make(src):
        dst = str(tmp_path / os.path.basename(src))
        shutil.copytree(src, dst)
        return dst
    return make


@pytest.fixture(scope="session")
def chromium():
    """Path of headless Chromium, or skip (make browser-deps installs Debian's chromium)."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            p = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60)
            if p.returncode == 0:
                return exe
    pytest.skip("no chromium on PATH; `make browser-deps` installs Debian's chromium "
                "(apt-get, as root); the browser tests need it")


@pytest.fixture(scope="session")
def fake_objective():
    """cfg -> the stand-in objective (`stand_in.Bowl`) on the config's search space."""
    return bowl_for


@pytest.fixture(scope="session")
def make_fake_config():
    return fake_config
