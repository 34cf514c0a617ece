"""Sharding a batch over devices (two forced CPU devices) gives the single-device results."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    import mjx_hexa as mh
    assert jax.device_count() == 2, jax.devices()
    scene = mh.make_scene()
    tasks = mh.stack_tasks([mh.make_task("circle", s, preset="fast") for s in ("glass", "silver", "graphite")])
    spec = mh.EpisodeSpec(trace_s=0.2, settle_s=0.1, ramp_s=0.1, hold_s=0.05, partial_trace=True)
    g = np.stack([mh.DEFAULT_GAINS, mh.EXPERT_GAINS, mh.DEFAULT_GAINS * 1.2])
    one = mh.evaluate(scene, g, tasks, spec, num_devices=1)
    two = mh.evaluate(scene, g, tasks, spec, num_devices=2)   # B = 3 is padded to 4, then cut
    assert two.reward.shape == (3,)
    np.testing.assert_allclose(np.asarray(one.reward), np.asarray(two.reward), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(one.tracking_error_m), np.asarray(two.tracking_error_m), rtol=1e-5)
    print("SHARDED_OK")
""")


def test_two_device_sharding_matches_one_device():
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED_OK" in out.stdout
