"""`mjx-hexa render` headless: frames, a GIF and a final PNG that is not blank; the poses it draws
are the simulated episode's."""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")
PROBE = "import mujoco; c = mujoco.GLContext(16, 16); c.make_current(); c.free(); print('ok')"


def _gl_backend():
    """The first headless GL backend that loads here (egl, then osmesa), or None."""
    tried = []
    for backend in ([os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else []) + ["egl", "osmesa"]:
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        p = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                           timeout=120)
        if p.returncode == 0 and "ok" in p.stdout:
            return backend
        tried.append(f"{backend}: {p.stderr.strip().splitlines()[-1] if p.stderr.strip() else p.returncode}")
    pytest.skip("no headless OpenGL backend loads (install libegl1 or libosmesa6: make gl-deps); "
                + "; ".join(tried))


def test_render_writes_frames_gif_and_a_non_blank_image(tmp_path):
    from PIL import Image

    backend = _gl_backend()
    out = str(tmp_path / "render")
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend, JAX_PLATFORMS="cpu", CI="true")
    p = subprocess.run([sys.executable, "-m", "mjx_hexa", "render", "--gains", "default", "--out", out, "-q",
                        "--width", "160", "--height", "120", "--fps", "5"],
                       env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    frames = sorted(os.listdir(os.path.join(out, "frames")))
    assert len(frames) >= 5
    img = np.asarray(Image.open(os.path.join(out, "final.png")).convert("RGB"), np.float64)
    assert img.shape == (120, 160, 3)
    assert img.std() > 10.0  # not one flat colour
    # The trace: strongly red pixels (the tool's path drawn on the wall) in the last frame only.
    red = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    first = np.asarray(Image.open(os.path.join(out, "frames", frames[0])).convert("RGB"), np.float64)
    red0 = (first[..., 0] > 150) & (first[..., 1] < 80) & (first[..., 2] < 80)
    assert red.sum() > 10 and red.sum() > red0.sum()
    gif = Image.open(os.path.join(out, "episode.gif"))
    assert gif.n_frames == len(frames)


def test_render_draws_the_simulated_episode(scene):
    """The poses render draws are the MJX episode's: placing the C MuJoCo model at each recorded
    qpos puts its tool tip where the rollout recorded it (no GL needed), and E_t is evaluate's."""
    import mujoco

    import mjx_hexa as mh
    from mjx_hexa.app import render

    task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
    spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
    episode, et = render.record_episode(scene, mh.EXPERT_GAINS, task, spec)
    k = len(episode["time_s"])
    assert k == spec.num_control_steps(scene.params.timestep_s) // render.RECORD_EVERY
    np.testing.assert_allclose(np.diff(episode["time_s"]), render.RECORD_EVERY * scene.params.timestep_s,
                               atol=1e-6)  # float32 time stamps
    model = mh.build_model(scene.params)
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool_tip")
    for i in range(0, k, 7):
        data.qpos[:] = episode["qpos"][i]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.site_xpos[site], episode["tip"][i], atol=1e-5)
    m = mh.evaluate(scene, mh.EXPERT_GAINS, task, dataclasses.replace(spec, record_every=0))
    assert et == float(np.asarray(m.tracking_error_m)[0])
    # the commanded path it draws is on the wall plane
    np.testing.assert_allclose(episode["surface"][:, 0], scene.params.wall_x_m, atol=1e-6)
