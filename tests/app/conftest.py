"""Fixtures of the app tests: learn runs made with a stand-in objective (no MJX; the only compile is
gp_jax's ask/tell, shared by every run of the same BO config in this process), the committed example
runs, and headless Chromium."""

import os
import shutil
import subprocess

import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa import config as cfgm
from mjx_hexa import learn, rewards

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")
EXAMPLES = os.path.join(ROOT, "docs", "examples")
# One BO config for every stand-in run, so ask/tell compile once per session.
FAKE_LEARN = {"learn.budget": 12, "learn.n_init": 4}
PEAK = np.array([9.0, 4.0])


def fake_metrics(gains):
    """Stand-in objective: E_t is a bowl over (Kt_xx, Kt_yy) with its minimum 2 cm at (9, 4);
    Kt_xx + Kt_yy > 24 fails with lost_contact, so runs have failures to mark."""
    g = np.asarray(gains, np.float64)
    et = 0.02 + 0.002 * np.sum((g[:, [0, 1]] - PEAK) ** 2, axis=1)
    failed = g[:, 0] + g[:, 1] > 24.0
    z = np.zeros(len(g), np.float32)
    return mh.Metrics(
        reward=np.where(failed, -100.0, -100.0 * et).astype(np.float32),
        terms=dict(position=(-100.0 * et).astype(np.float32), rotation=z, gains=z),
        tracking_error_m=et.astype(np.float32), rotation_error_rad=z, failed=failed,
        failure_reason=np.where(failed, rewards.LOST_CONTACT, rewards.OK).astype(np.int32),
        failure_time_s=np.where(failed, 0.5, -1.0).astype(np.float32),
        peak_contact_force_n=z + 1.0, mean_contact_force_n=z + 0.5, contact_fraction=z + 1.0,
        saturation_fraction=z)


def fake_config(out, **over):
    return cfgm.load(TINY, {"run.out": out, **FAKE_LEARN, **over})


@pytest.fixture(scope="session")
def fake_run(tmp_path_factory):
    """A finished stand-in learn run (12 evaluations, 2 gains, some failures)."""
    out = str(tmp_path_factory.mktemp("fake") / "run")
    learn.learn(fake_config(out), evaluate_fn=fake_metrics, show_progress="never", echo=None)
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
    return fake_metrics


@pytest.fixture(scope="session")
def make_fake_config():
    return fake_config
