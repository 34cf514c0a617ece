"""tools/hlo_summary.py: HLO instructions counted, the largest arrays sized at their element width,
and a file without HLO refused."""

import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import hlo_summary  # noqa: E402

HLO = """\
HloModule jit_f, entry_computation_layout={(f32[3,4]{1,0})->f32[3,4]{1,0}}

%add (a: f64[], b: f64[]) -> f64[] {
  %a = f64[] parameter(0)
  %b = f64[] parameter(1)
  ROOT %s = f64[] add(f64[] %a, f64[] %b)
}

ENTRY %main (x: f32[3,4]) -> f32[3,4] {
  %x = f32[3,4]{1,0} parameter(0)
  %m = pred[100,100]{1,0} constant({...})
  %w = f64[10,10]{1,0} broadcast(f64[] %a), dimensions={}
  ROOT %y = f32[3,4]{1,0} multiply(f32[3,4]{1,0} %x, f32[3,4]{1,0} %x)
}
"""


def test_instructions_are_counted_and_arrays_sized_by_their_element_width():
    s = hlo_summary.summarize(HLO, top=3)
    assert s["instructions"] == 7  # 3 in %add, 4 in the entry; the headers are not instructions
    # pred: 1 byte an element (10,000 B), f64 8 (800 B), f32 4 (48 B); scalars last
    assert s["largest"] == [["pred", [100, 100], 0.01], ["f64", [10, 10], 0.0008], ["f32", [3, 4], 4.8e-05]]


def test_a_jax_programs_hlo_names_its_argument(tmp_path, capsys):
    text = jax.jit(lambda x: jnp.sin(x) * 2.0).lower(jnp.ones((64, 32), jnp.float32)).as_text(dialect="hlo")
    s = hlo_summary.summarize(text, top=1)
    assert s["instructions"] >= 3 and s["largest"] == [["f32", [64, 32], 64 * 32 * 4 / 1e6]]
    path = tmp_path / "m.txt"
    path.write_text(text)
    assert hlo_summary.main([str(path), "--top", "1", "--json", str(tmp_path / "s.json")]) == 0
    assert "f32[64,32]" in capsys.readouterr().out and (tmp_path / "s.json").exists()
    (tmp_path / "empty.txt").write_text("no hlo here\n")
    assert hlo_summary.main([str(tmp_path / "empty.txt")]) == 2
    assert "has no HLO instructions" in capsys.readouterr().err
