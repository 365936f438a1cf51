"""The window graph: counts from the paper and a hand-written two-frame edge_index."""

from __future__ import annotations

import numpy as np
import pytest

from shared.layout import FRAME_LAYOUT


@pytest.mark.parametrize("n_w", [1, 2, 5, 40, 150])
def test_counts_match_paper(n_w: int) -> None:
    ei = FRAME_LAYOUT.edge_index(n_w)
    spatial = FRAME_LAYOUT.spatial_edge_index(n_w)
    temporal = FRAME_LAYOUT.temporal_edges(n_w)
    assert FRAME_LAYOUT.n_nodes * n_w == 8 * n_w
    assert ei.max() < 8 * n_w
    assert spatial.shape == (2, 16 * n_w)
    assert temporal.shape == (2, 8 * (n_w - 1))
    assert ei.shape == (2, 16 * n_w + 2 * 8 * (n_w - 1))
    assert len({tuple(c) for c in ei.T}) == ei.shape[1]  # no duplicate entries
    assert not (ei[0] == ei[1]).any()  # self-loops are GCNConv's business


def test_two_frame_edge_index_by_hand() -> None:
    frame = [(0, 1), (1, 2), (2, 3), (3, 4), (3, 6), (3, 5), (4, 5), (5, 7)]
    pairs = []
    for f in (0, 8):
        for a, b in frame:
            pairs += [(a + f, b + f), (b + f, a + f)]
    pairs += [(j, j + 8) for j in range(8)] + [(j + 8, j) for j in range(8)]
    want = np.array(sorted(pairs)).T
    got = FRAME_LAYOUT.edge_index(2)
    got = got[:, np.lexsort((got[1], got[0]))]
    np.testing.assert_array_equal(got, want)


def test_edges_are_the_paper_blazepose_connections() -> None:
    landmark = {0: 11, 1: 12, 2: 14, 3: 16, 4: 18, 5: 20, 6: 22, 7: "object"}
    named = {tuple(sorted((landmark[a], landmark[b]), key=str)) for a, b in FRAME_LAYOUT.edges}
    paper = {(11, 12), (12, 14), (14, 16), (16, 18), (16, 22), (16, 20), (18, 20), (20, "object")}
    assert named == {tuple(sorted(p, key=str)) for p in paper}


def test_window_size_must_be_positive() -> None:
    with pytest.raises(ValueError, match="window size"):
        FRAME_LAYOUT.edge_index(0)
