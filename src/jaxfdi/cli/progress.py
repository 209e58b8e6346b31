"""Progress bars for the command line: the library reports ``progress(done, total, info)``."""

from __future__ import annotations

from tqdm import tqdm


class Bar:
    """A tqdm bar fed by the library's progress callbacks; ``enabled=False`` draws nothing.

    Use as a context manager; the bar opens at the first report (so a resumed run starts at
    the work already done) and closes on exit.
    """

    def __init__(self, desc: str, unit: str = "it", enabled: bool = True):
        self.desc, self.unit, self.enabled, self.bar = desc, unit, enabled, None

    def __call__(self, done: int, total: int | None, info: dict) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            self.bar = tqdm(total=total, initial=0, desc=self.desc, unit=self.unit, dynamic_ncols=True)
        self.bar.update(done - self.bar.n)
        if info:
            self.bar.set_postfix(info, refresh=False)

    def __enter__(self) -> Bar:
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()
