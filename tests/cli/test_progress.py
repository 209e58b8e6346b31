"""``jaxfdi.cli.progress``: the bar follows absolute counts and can be switched off."""

from jaxfdi.cli.progress import Bar


def test_progress_bar_follows_absolute_counts(capsys):
    with Bar("x", "it") as bar:
        bar(3, 10, {})
        bar(7, 10, {"rate": "1"})
        assert bar.bar.n == 7 and bar.bar.total == 10
    with Bar("y", enabled=False) as off:
        off(1, 2, {})
        assert off.bar is None
