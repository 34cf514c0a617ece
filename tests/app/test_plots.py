"""Figure helpers: the physics footer keeps a figure's pixels and names the setting it was made with."""

import numpy as np

from mjx_hexa.app import plots


def test_footer_keeps_the_pixels_and_adds_rows_below(tmp_path):
    plt = plots._mpl()
    rng = np.random.default_rng(0)
    img = rng.random((60, 400, 3))
    path = str(tmp_path / "f.png")
    plt.imsave(path, img)
    before = plt.imread(path)
    plots.add_footer(path, "physics: short")
    one = plt.imread(path)
    assert one.shape[1] == before.shape[1] and one.shape[0] == before.shape[0] + 25  # one line
    np.testing.assert_allclose(one[: before.shape[0], :, :3], before[:, :, :3], atol=1 / 255)
    plt.imsave(path, img)
    plots.add_footer(path, "physics: a long footer line " * 6)  # too long for 400 px: wrapped
    assert plt.imread(path).shape[0] > one.shape[0]


def test_physics_label_names_the_setting_or_says_it_is_not_recorded():
    rec = dict(physics=dict(solver_iterations=4, solver_ls_iterations=4, motor_dyntype="filterexact"))
    assert plots.physics_label(rec) == ("physics: MuJoCo Newton solver, 4 iterations (4 line search), "
                                        "motor lag filterexact")
    assert "not recorded" in plots.physics_label({}) and "1-iteration" in plots.physics_label(None)
    # since physics became a study setting, the record is "physics_record" and names the step
    fused = dict(physics="fused", physics_record=dict(rec["physics"], step="fused"))
    assert plots.physics_label(fused).startswith("physics: fused step")
    mjx = dict(physics="mjx", physics_record=dict(rec["physics"], step="mjx"))
    assert plots.physics_label(mjx) == plots.physics_label(rec)
