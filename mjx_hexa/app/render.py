"""Frames of an episode from MuJoCo's offscreen renderer: the drone, the wall and the drawn trace.

What is drawn is the MJX episode itself: `record_episode` simulates it with `sim.evaluate`, whose
trace records the free-joint pose (qpos) every RECORD_EVERY control steps, and `render_frames`
poses a C MuJoCo model of the same scene at each recorded pose (no physics is run here).

Headless rendering needs an OpenGL backend chosen before `mujoco` is imported: MUJOCO_GL=egl
(GPU machines, or Mesa's EGL on a CPU) or MUJOCO_GL=osmesa (CPU, libosmesa6).
"""

from __future__ import annotations

import dataclasses
import math
import os

import jax
import mujoco
import numpy as np

from ..sim.evaluation import evaluate
from ..sim.model import HexaParams, build_model
from ..sim.scene import Scene
from ..sim.task import EpisodeSpec, Task

# Control steps between recorded poses: 10 ms at 500 Hz, fine enough for the drawn trace.
RECORD_EVERY = 5
_TRACE_RGBA = np.array([0.85, 0.05, 0.05, 1.0], np.float32)
_PATH_RGBA = np.array([0.1, 0.1, 0.1, 0.5], np.float32)


def record_episode(scene: Scene, gains, task: Task, spec: EpisodeSpec) -> tuple[dict, float]:
    """Simulate one episode and return its recorded trace and E_t (m).

    The trace (numpy, K = recorded steps): time_s (K,), qpos (K, 7), tip (K, 3), surface (K, 3),
    tracing (K,) bool, in_contact (K,) bool (tip within the contact margin of the wall).
    """
    if not spec.record_every:
        spec = dataclasses.replace(spec, record_every=RECORD_EVERY)
    m = evaluate(scene, np.asarray(gains)[None], task, spec)
    tr = jax.tree_util.tree_map(lambda a: np.asarray(a)[0], m.trace)
    tip = tr["tool_pos"].astype(np.float64)
    episode = dict(time_s=tr["time_s"].astype(np.float64), qpos=tr["qpos"].astype(np.float64),
                   tip=tip, surface=tr["surface_pos"].astype(np.float64), tracing=tr["tracing"],
                   in_contact=tip[:, 0] >= scene.params.wall_x_m - spec.contact_margin_m)
    return episode, float(np.asarray(m.tracking_error_m)[0])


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


def render_frames(params: HexaParams, episode: dict, width=480, height=360, fps=20, max_frames=400,
                  azimuth=-30.0, elevation=-12.0, distance=None, on_frame=None):
    """RGB frames (N, height, width, 3) uint8 of a recorded episode, and their times (N,).

    Each frame shows the drone at that time, the commanded path (thin, grey) and the trace the tool
    tip has drawn on the wall so far (red: tip within the contact margin of the wall).
    """
    p = params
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
