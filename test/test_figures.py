"""The top-view picture (make demo's demo_top_view.png, the benchmark's top_*.png): one scale for every panel,
side by side for a drive of the demo's shape, and the sparse returns marked on the imagined panel."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.evaluation import figures


@pytest.fixture
def drawn(monkeypatch):
    """The figures top_views draws (kept open past its savefig)."""
    kept = []
    monkeypatch.setattr(figures.plt, 'close', kept.append)
    yield kept
    monkeypatch.undo()
    for fig in kept:
        figures.plt.close(fig)


def _drive(length: float, width: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A straight north-south drive of ``length`` m and a map ``width`` m either side of it."""
    path = np.stack([np.zeros(200), np.linspace(0.0, -length, 200), np.zeros(200)], axis=1)
    gt = np.stack([rng.uniform(-width, width, 5000), rng.uniform(-length, 0.0, 5000), rng.uniform(-2, 8, 5000)],
                  axis=1)
    return path, gt


def test_top_views_side_by_side_at_one_scale_with_the_sparse_returns(tmp_path, drawn):
    rng = np.random.default_rng(0)
    path, gt = _drive(460.0, 60.0, rng)
    imagined = gt[:3000] + rng.normal(0, 0.5, (3000, 3))
    sparse = gt[:40]
    out = figures.top_views(tmp_path / 'top.png', gt, {'imagined (Mode 3)': imagined}, path, 1.73, 'demo',
                            sparse=sparse)
    assert out.is_file()
    (fig,) = drawn
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert len(axes) == 2
    truth, ours = axes
    assert truth.get_xlim() == ours.get_xlim() and truth.get_ylim() == ours.get_ylim()
    assert truth.get_aspect() == ours.get_aspect() == 1.0
    # side by side: one row, the imagined panel right of the ground truth's, close to it
    a, b = truth.get_position(), ours.get_position()
    assert abs(a.y0 - b.y0) < 1e-6 and b.x0 > a.x1
    assert b.x0 - a.x1 < 0.1 * a.width
    # the sparse returns: marked on the imagined panel only

    def marked(ax) -> int:
        return sum(len(c.get_offsets()) for c in ax.collections if len(c.get_offsets()) == len(sparse))

    assert marked(ours) == len(sparse) and marked(truth) == 0
    assert 'sparse returns' in ours.get_legend().get_texts()[0].get_text()


def test_top_views_stacks_the_panels_of_a_long_east_west_drive(tmp_path, drawn):
    rng = np.random.default_rng(1)
    path, gt = _drive(800.0, 30.0, rng)
    path, gt = path[:, [1, 0, 2]], gt[:, [1, 0, 2]]  # the same drive turned east-west
    figures.top_views(tmp_path / 'top.png', gt, {'Mode 1': gt, 'Mode 3': gt}, path, 1.73, 'benchmark')
    (fig,) = drawn
    axes = [ax for ax in fig.axes if ax.get_title()]
    x0 = {round(ax.get_position().x0, 6) for ax in axes}
    assert len(axes) == 3 and len(x0) == 1  # one column
    assert len({ax.get_xlim() for ax in axes}) == 1
