"""tools/compile_log_summary.py: JAX's compile log summed per stage, cache hits counted, and a log
without compile lines refused."""

import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import compile_log_summary  # noqa: E402

LOG = """\
WARNING:jax._src.dispatch:Finished tracing + transforming _ask for pjit in 2.5 sec
WARNING:jax._src.dispatch:Finished tracing _init_batch for jit in 0.25 sec
WARNING:jax._src.dispatch:Finished jaxpr to MLIR module conversion jit(call) in 0.125 sec
WARNING:jax._src.compiler:Persistent compilation cache hit for 'jit_call' with key 'jit_call-32'
WARNING:jax._src.dispatch:Finished XLA compilation of jit(call) in 1.5 sec
WARNING:jax._src.dispatch:Finished XLA compilation of jit(local) in 0.5 sec
an unrelated line
"""


def test_stages_are_summed_and_the_slowest_listed():
    s = compile_log_summary.summarize(LOG.splitlines(), top=2)
    assert s["stages"] == {"trace": dict(seconds=2.75, count=2), "lower": dict(seconds=0.125, count=1),
                           "compile": dict(seconds=2.0, count=2)}
    assert s["cache_hits"] == 1
    assert s["slowest"] == [[2.5, "trace", "_ask"], [1.5, "compile", "jit(call)"]]


def test_a_real_jax_log_parses(tmp_path, caplog):
    # the format is JAX's own: log a compile of this JAX and read it back
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level("WARNING"):
            jax.jit(lambda x: jnp.sin(x) * 3.0)(jnp.arange(7.0)).block_until_ready()
    finally:
        jax.config.update("jax_log_compiles", False)
    s = compile_log_summary.summarize(caplog.text.splitlines())
    assert s["stages"]["trace"]["count"] >= 1 and s["stages"]["compile"]["count"] >= 1


def test_a_log_without_compile_lines_is_refused(tmp_path, capsys):
    log = tmp_path / "plain.log"
    log.write_text("nothing compiled here\n")
    assert compile_log_summary.main([str(log)]) == 2
    assert "JAX_LOG_COMPILES=1" in capsys.readouterr().err
    assert compile_log_summary.main([str(tmp_path / "missing.log")]) == 2
    good = tmp_path / "good.log"
    good.write_text(LOG)
    assert compile_log_summary.main([str(good), "--json", str(tmp_path / "s.json")]) == 0
    assert (tmp_path / "s.json").exists()
