"""Frames of an episode from MuJoCo's offscreen renderer: the drone, the wall and the drawn trace.

The episode is replayed in C MuJoCo with the same controller (`rollout.control_law`) and command
as the MJX rollout, recording the full pose each control step (the MJX rollout keeps only
downsampled tool positions). Contact in C MuJoCo and MJX differs at the micrometre scale, so the
replayed path is close to, not bit-equal with, the simulated one; the figure is an illustration.

Headless rendering needs an OpenGL backend chosen before `mujoco` is imported: MUJOCO_GL=egl
(GPU machines, or Mesa's EGL on a CPU) or MUJOCO_GL=osmesa (CPU, libosmesa6).
"""

from __future__ import annotations

import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .model import MIN_FRICTION, build_model
from .rollout import Scene, control_law
from .task import EpisodeSpec, Task
from .trajectories import DEFAULT_PATHS, command

_TRACE_RGBA = np.array([0.85, 0.05, 0.05, 1.0], np.float32)
_PATH_RGBA = np.array([0.1, 0.1, 0.1, 0.5], np.float32)


def replay_episode(scene: Scene, gains, task: Task, spec: EpisodeSpec, paths=DEFAULT_PATHS,
                   parameterisation="source") -> dict:
    """Run one episode in C MuJoCo and record every control step.

    Returns dict of numpy arrays: time_s (K,), qpos (K, 7), qvel (K, 6), act (K, 6), tip (K, 3),
    surface (K, 3), tracing (K,) bool, in_contact (K,) bool; K <= number of control steps (the
    replay stops early if the state stops being finite).
    """
    from .gains import to_physical

    p = scene.params
    model = build_model(p)
    mu = max(float(np.asarray(task.friction)), MIN_FRICTION)
    model.pair_friction[:, 0:2] = mu
    data = mujoco.MjData(model)
    tool_offset = np.array([p.tool_length_m, 0.0, 0.0])

    @jax.jit
    def step_inputs(qpos, qvel, t):
        cmd_pos, cmd_vel, surface, tracing = command(t, task_j, paths, p.wall_x_m, spec.settle_s,
                                                     spec.ramp_s, spec.hold_s)
        thrust, _ = control_law(scene, kphys, qpos, qvel, cmd_pos.astype(qpos.dtype),
                                cmd_vel.astype(qpos.dtype))
        return thrust, surface, tracing

    # The scene is float32: trace the controller in float32 even when gp_jax has turned x64 on.
    with jax.enable_x64(False):
        task_j = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x), jnp.float32), task)
        task_j = dataclasses.replace(task_j, shape_id=jnp.asarray(np.asarray(task.shape_id), jnp.int32))
        kphys = to_physical(jnp.asarray(gains, jnp.float32), scene.controller_mass_kg,
                            scene.controller_inertia_kgm2, parameterisation)
        _, _, start, _ = command(jnp.float32(0.0), task_j, paths, p.wall_x_m, spec.settle_s,
                                 spec.ramp_s, spec.hold_s)
        body0 = np.asarray(start, np.float64) - [spec.standoff_m, 0.0, 0.0] - tool_offset
        data.qpos[:] = np.concatenate([body0, [1.0, 0.0, 0.0, 0.0]])
        data.act[:] = np.asarray(scene.hover_thrust, np.float64)
        mujoco.mj_forward(model, data)
        dt_ctrl = p.timestep_s * spec.control_decimation
        n = spec.num_control_steps(p.timestep_s)
        rec = {k: [] for k in ("time_s", "qpos", "qvel", "act", "tip", "surface", "tracing")}
        for k in range(n):
            t = k * dt_ctrl
            thrust, surface, tracing = step_inputs(jnp.asarray(data.qpos, jnp.float32),
                                                   jnp.asarray(data.qvel, jnp.float32), jnp.float32(t))
            tip = data.qpos[:3] + _quat_rotate(data.qpos[3:7], tool_offset)
            for name, v in (("time_s", t), ("qpos", data.qpos.copy()), ("qvel", data.qvel.copy()),
                            ("act", data.act.copy()), ("tip", tip), ("surface", np.asarray(surface)),
                            ("tracing", bool(tracing))):
                rec[name].append(v)
            data.ctrl[:] = np.asarray(thrust, np.float64)
            for _ in range(spec.control_decimation):
                mujoco.mj_step(model, data)
            if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
                break
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["in_contact"] = out["tip"][:, 0] >= p.wall_x_m - spec.contact_margin_m
    return out


def _quat_rotate(q, v):
    res = np.zeros(3)
    mujoco.mju_rotVecQuat(res, np.asarray(v, np.float64), np.asarray(q, np.float64))
    return res


def tracking_error_m(episode: dict) -> float:
    """E_t of a replayed episode: sum over axes of the RMS tip-to-target error while tracing."""
    tr = episode["tracing"]
    if not np.any(tr):
        return float("nan")
    e = episode["surface"][tr] - episode["tip"][tr]
    return float(np.sum(np.sqrt(np.mean(e**2, axis=0))))


def _add_segment(scn, a, b, width_px, rgba):
    # Line geoms (width in pixels) cost little on software GL, unlike hundreds of capsule meshes.
    if scn.ngeom >= scn.maxgeom:
        return
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.zeros(9), rgba)
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width_px, np.asarray(a, np.float64),
                         np.asarray(b, np.float64))
    scn.ngeom += 1


def _polyline(scn, pts, width, rgba, max_segments):
    if len(pts) < 2:
        return
    idx = np.unique(np.linspace(0, len(pts) - 1, min(len(pts), max_segments + 1)).astype(int))
    for i, j in zip(idx[:-1], idx[1:]):
        _add_segment(scn, pts[i], pts[j], width, rgba)


def render_frames(scene: Scene, episode: dict, width=480, height=360, fps=20, max_frames=400,
                  azimuth=-30.0, elevation=-12.0, distance=None, on_frame=None):
    """RGB frames (N, height, width, 3) uint8 of a replayed episode, and their times (N,).

    Each frame shows the drone at that time, the commanded path (thin, grey) and the trace the tool
    tip has drawn on the wall so far (red: tip within the contact margin of the wall).
    """
    p = scene.params
    model = build_model(p)
    data = mujoco.MjData(model)
    t = episode["time_s"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    stride = max(1, int(round(1.0 / (fps * dt))))
    stride = max(stride, int(math.ceil(len(t) / max_frames)))
    frames_at = list(range(0, len(t), stride))
    if frames_at[-1] != len(t) - 1:
        frames_at.append(len(t) - 1)
    wall = p.wall_x_m - 0.003  # draw just in front of the wall plane
    surface = episode["surface"][episode["tracing"]]
    path_pts = np.column_stack([np.full(len(surface), wall), surface[:, 1], surface[:, 2]])
    extent = np.ptp(surface[:, 1:], axis=0).max() if len(surface) else 0.3
    center = (np.array([p.wall_x_m - 0.3, *surface[:, 1:].mean(0)]) if len(surface)
              else episode["tip"][0])
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = center
    cam.distance = distance if distance is not None else 1.1 + 2.0 * extent
    cam.azimuth = azimuth
    cam.elevation = elevation
    opt = mujoco.MjvOption()
    frames = []
    with mujoco.Renderer(model, height, width, max_geom=4000) as renderer:
        for k in frames_at:
            data.qpos[:] = episode["qpos"][k]
            data.qvel[:] = episode["qvel"][k]
            data.act[:] = episode["act"][k]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam, scene_option=opt)
            scn = renderer.scene
            # Software GL (OSMesa / Mesa EGL) spends most of a frame on shadows and the wall's
            # mirror image; neither helps read the trace.
            scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            _polyline(scn, path_pts, 1.5, _PATH_RGBA, 200)
            drawn = episode["in_contact"][: k + 1] & episode["tracing"][: k + 1]
            tip = episode["tip"][: k + 1][drawn]
            if len(tip):
                pts = np.column_stack([np.full(len(tip), wall - 0.001), tip[:, 1], tip[:, 2]])
                _draw_contact_runs(scn, pts, np.flatnonzero(drawn))
            frames.append(renderer.render().copy())
            if on_frame is not None:
                on_frame(len(frames), len(frames_at))
    return np.stack(frames), t[frames_at]


def _draw_contact_runs(scn, pts, steps):
    """Polylines of consecutive contact steps (a lift-off breaks the line)."""
    breaks = np.flatnonzero(np.diff(steps) > 1) + 1
    for run in np.split(np.arange(len(pts)), breaks):
        if len(run) == 1:
            _add_segment(scn, pts[run[0]], pts[run[0]] + [0, 1e-3, 0], 4.0, _TRACE_RGBA)
        else:
            _polyline(scn, pts[run], 4.0, _TRACE_RGBA, 400)


def is_blank(img, min_std=3.0) -> bool:
    """True for an image of (nearly) one colour: what a failed GL context produces."""
    return float(np.asarray(img, np.float64).std()) < min_std


def write_outputs(frames, times, out_dir, label="", gif=True, png=True, fps=20) -> dict:
    """PNG frames (out_dir/frames/frame_0000.png ...), the last frame as final.png, and an animated
    GIF (out_dir/episode.gif). Returns the written paths."""
    from PIL import Image, ImageDraw

    os.makedirs(out_dir, exist_ok=True)
    images = []
    for img, t in zip(frames, times):
        im = Image.fromarray(img)
        ImageDraw.Draw(im).text((8, 6), f"t = {t:5.2f} s  {label}", fill=(10, 10, 10))
        images.append(im)
    paths = dict(final=os.path.join(out_dir, "final.png"))
    images[-1].save(paths["final"], optimize=True)
    if png:
        fdir = os.path.join(out_dir, "frames")
        os.makedirs(fdir, exist_ok=True)
        for i, im in enumerate(images):
            im.save(os.path.join(fdir, f"frame_{i:04d}.png"))
        paths["frames"] = fdir
    if gif:
        paths["gif"] = os.path.join(out_dir, "episode.gif")
        images[0].save(paths["gif"], save_all=True, append_images=images[1:],
                       duration=max(20, int(round(1000 / fps))), loop=0, optimize=False)
    return paths
