"""``jaxfdi.viz.sensitivity``: the signature heatmap shows ``log10`` of the normalised sensitivities
and a dot on every entry of the signature."""

import numpy as np

from jaxfdi.viz.figures import new_figure
from jaxfdi.viz.sensitivity import FLOOR, plot_signature, signature_figure


def test_the_heatmap_and_its_dots():
    normalised = np.array([[1.0, 0.0, 0.5], [1e-9, 1.0, 1e-3]])
    signature = normalised > 1e-3 * 2
    fig, ax = new_figure()
    image = plot_signature(ax, normalised, signature, ("r1", "r2"), ("A1", "E1", "Gx"), title="x")
    np.testing.assert_allclose(image.get_array(), np.log10(np.maximum(normalised, FLOOR)))
    assert image.get_clim() == (np.log10(FLOOR), 0.0)
    (dots,) = ax.collections
    np.testing.assert_array_equal(dots.get_offsets(), np.argwhere(signature)[:, ::-1])  # (column, row) of each True
    assert [t.get_text() for t in ax.get_xticklabels()] == ["A1", "E1", "Gx"] and [t.get_text() for t in ax.get_yticklabels()] == ["r1", "r2"]
    assert ax.get_title() == "x"


def test_one_panel_per_output_set_and_one_colour_bar():
    panel = dict(normalised=np.eye(2), signature=np.eye(2, dtype=bool), residual_names=("a", "b"), fault_names=("F", "G"), title="p")
    fig = signature_figure([panel, dict(panel, title="q")])
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[:2] == ["p", "q"] and len(fig.axes) == 3  # two heatmaps and the colour bar
