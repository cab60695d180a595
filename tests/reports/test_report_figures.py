"""Figure helpers: the blank check, histograms and off-screen cloud renders."""

from __future__ import annotations

import numpy as np
import pytest

from reports import figures as F
from reports.render3d import Layer, render_cloud, subsample


def test_blank_image_detected_and_histogram_is_not(tmp_path):
    fig, ax = F.new_figure()
    ax.set_axis_off()
    blank = F.save_png(fig, tmp_path / "blank.png")
    assert F.is_blank(blank)
    h = F.histogram(np.random.default_rng(0).normal(size=1000), tmp_path / "h.png", "x", "t", marks=(1.0,))
    assert not F.is_blank(h)


def test_subsample_is_deterministic_and_bounded():
    a, b = subsample(10_000, 100, seed=3), subsample(10_000, 100, seed=3)
    assert np.array_equal(a, b) and len(a) == 100 and np.all(np.diff(a) > 0)
    assert len(subsample(50, 100)) == 50


@pytest.mark.slow
@pytest.mark.parametrize("view", ["top", "side"])
def test_render_colours_by_scalar(tmp_path, view):
    rng = np.random.default_rng(1)
    xyz = rng.uniform(0, 10, (5000, 3))
    r = render_cloud([Layer(xyz, xyz[:, 2]), Layer(xyz + 12, color="#d62728", label="other")],
                     tmp_path / f"{view}.png", view=view, max_points=4000, window=(400, 300))
    assert r.path.is_file() and r.n_points <= 4000
    assert F.image_variance(r.path) > 1e-3
    import matplotlib.image as mpimg

    img = mpimg.imread(str(r.path))[..., :3]
    # the colour map is used: many distinct colours, not one flat colour
    assert len(np.unique((img.reshape(-1, 3) * 255).astype(int), axis=0)) > 50


def test_render_rejects_empty(tmp_path):
    with pytest.raises(ValueError):
        render_cloud([Layer(np.full((10, 3), np.nan))], tmp_path / "x.png")


def test_ceiling_mask_drops_only_a_ceiling():
    from reports.sections.maps import ceiling_mask

    rng = np.random.default_rng(0)
    room = np.r_[rng.uniform(0, 2.5, 800), np.full(200, 3.0)]  # 20 % of the points on a ceiling at 3 m
    keep = ceiling_mask(room)
    assert keep[:800].mean() > 0.95 and not keep[800:].any()
    outdoor = rng.uniform(0, 30, 1000)  # no slab: nothing removed (but the top 0.5 % outliers)
    assert ceiling_mask(outdoor).mean() == 1.0
    assert ceiling_mask(np.zeros(500)).all()  # a flat cloud is all "slab": kept whole


@pytest.mark.slow
def test_importing_figure_modules_leaves_the_global_backend_alone():
    import subprocess
    import sys

    code = ("import sys, matplotlib\n"
            "matplotlib.rcParams['backend'] = 'svg'\n"
            "import toolkit.evaluation.figures, toolkit.evaluation.c2c, toolkit.evaluation.planes\n"
            "import reports.figures, reports.build\n"
            "from toolkit.evaluation.figures import new_figure, save_figure, close\n"
            "fig = new_figure(); fig.add_subplot().plot([0, 1]); import tempfile, pathlib\n"
            "d = pathlib.Path(tempfile.mkdtemp()); save_figure(fig, d, 'x'); close(fig)\n"
            "assert (d / 'x.png').stat().st_size > 500\n"
            "print(matplotlib.rcParams['backend'], 'matplotlib.pyplot' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["svg", "False"]
