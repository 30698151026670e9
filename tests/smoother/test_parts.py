"""Windows of a long part tile it: every row is kept once, from a window that solved it."""

from __future__ import annotations

import numpy as np

from ahrsref.smoother.parts import window_spans


def test_window_spans_tile_every_part():

    for n in range(700, 40001, 173):  # spans from 7 s to 400 s at 100 Hz
        t = np.arange(n) * 0.01
        for window_s, overlap_s in ((70.0, 17.5), (10.0, 0.001), (3600.0, 120.0)):
            spans = window_spans(t, 0, n, window_s, overlap_s)
            assert spans[0][0] == 0 and spans[-1][1] == n
            for (a, b, s0, e0), nxt in zip(spans, [*spans[1:], None], strict=True):
                assert s0 <= a < b <= e0  # each window solves the rows it keeps
                assert nxt is None or nxt[0] == b  # kept rows tile, none lost or twice
            if len(spans) > 1:
                assert min(e0 - s0 for _, _, s0, e0 in spans) >= 0.9 * window_s / 0.01  # no sliver window


