"""``jaxfdi.seeds``: named random streams are reproducible, distinct and ``SeedSequence`` children."""

import numpy as np
import pytest

from jaxfdi import seeds


def test_seed_streams_are_reproducible_distinct_and_named():
    a = seeds.stream_seed(7, "tune_faulty", 3)
    assert a == seeds.stream_seed(7, "tune_faulty", 3)
    drawn = {seeds.stream_seed(s, name, i) for s in (0, 1) for name in seeds.STREAMS for i in range(20)}
    assert len(drawn) == 2 * len(seeds.STREAMS) * 20  # no collisions between seeds, streams, entries
    # a stream is the child SeedSequence(seed).spawn would give
    child = np.random.SeedSequence(7).spawn(seeds.STREAMS.index("tune_faulty") + 1)[-1].spawn(4)[-1]
    assert np.array_equal(seeds.stream(7, "tune_faulty", 3).generate_state(2), child.generate_state(2))
    with pytest.raises(ValueError, match="unknown random stream"):
        seeds.stream(0, "no_such_stream")
