"""``jaxfdi.viz.figures``: figures of the object API (no pyplot; importing ``jaxfdi.viz`` loads no
pyplot, ``tests/sim/test_devices.py``), written atomically."""

from matplotlib.figure import Figure

from jaxfdi.viz.figures import JOINT_COLOURS, new_figure, save_figure

PNG = b"\x89PNG\r\n\x1a\n"


def test_new_figure_is_pyplot_free_and_save_figure_is_atomic(tmp_path):
    fig, axes = new_figure(2, 3, figsize=(4, 3), squeeze=False)
    assert isinstance(fig, Figure) and axes.shape == (2, 3) and tuple(fig.get_size_inches()) == (4.0, 3.0)
    fig, ax = new_figure()
    ax.plot([0, 1], [1, 0], color=JOINT_COLOURS[0])
    path = save_figure(fig, tmp_path / "new" / "sub" / "f.png")  # the folders are made
    assert path == tmp_path / "new" / "sub" / "f.png" and path.read_bytes()[:8] == PNG
    assert sorted(p.name for p in path.parent.iterdir()) == ["f.png"]  # no temporary file left
    save_figure(fig, path)  # over an earlier figure: replaced
    assert path.read_bytes()[:8] == PNG
    assert len(set(JOINT_COLOURS)) == len(JOINT_COLOURS) >= 3
