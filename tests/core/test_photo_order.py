"""The elimination order of the photos (``core.sparse_normal.photo_order``): a narrow band from the graph alone."""
import numpy as np
import pytest
from scipy.sparse import csgraph
import scipy.sparse as sp

from triplet_at.core.sparse_normal import band_measures, build_structure, photo_order


def _block_pairs(n_strips: int, n_photos: int, labels: np.ndarray):
    """The S pattern (block_row, block_col) of a block: a photo shares points with the two before and after it
    in its strip and with those five places in the neighbouring strips (60 % forward, 30 % side overlap);
    photo (strip s, place i) is called ``labels[s * n_photos + i]``."""
    s, i = np.divmod(np.arange(n_strips * n_photos), n_photos)
    ds, di = np.meshgrid([-1, 0, 1], np.arange(-2, 3), indexing="ij")
    s2, i2 = s[:, None] + ds.ravel(), i[:, None] + di.ravel()
    ok = (s2 >= 0) & (s2 < n_strips) & (i2 >= 0) & (i2 < n_photos)
    row = np.broadcast_to(np.arange(len(s))[:, None], ok.shape)[ok]
    col = (s2 * n_photos + i2)[ok]
    return labels[row], labels[col]


def _graph(n, rows, cols):
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))


@pytest.mark.parametrize("n_strips, n_photos", [(20, 50), (50, 20), (10, 50)])
def test_block_is_ordered_across_its_short_side_whatever_the_photo_ids(n_strips, n_photos):
    """A block wider than a few strips: the band is about two columns of photos across the short side
    (2 x 20 for 20 x 50, either way round), narrower than reverse Cuthill-McKee's from a corner, and the
    same for any numbering of the photos."""
    n = n_strips * n_photos
    short = min(n_strips, n_photos)
    bands = set()
    for seed in range(3):
        labels = np.random.default_rng(seed).permutation(n)
        rows, cols = _block_pairs(n_strips, n_photos, labels)
        order = photo_order(n, rows, cols)
        assert np.array_equal(np.sort(order), np.arange(n))
        g = _graph(n, rows, cols)
        band, _ = band_measures(g, order)
        rcm_band, _ = band_measures(g, csgraph.reverse_cuthill_mckee(g, symmetric_mode=True))
        assert band <= 2 * short + 3 and band < rcm_band
        bands.add(band)
    assert len(bands) == 1


def test_strip_keeps_the_narrowest_band_and_parts_are_ordered_each():
    """A strip: band 2 (no order does better with four neighbours a photo); two separate blocks: every
    photo ordered once, the band that of the wider block alone."""
    rows, cols = _block_pairs(1, 300, np.random.default_rng(1).permutation(300))
    assert band_measures(_graph(300, rows, cols), photo_order(300, rows, cols))[0] == 2
    r1, c1 = _block_pairs(6, 20, np.arange(120))
    r2, c2 = _block_pairs(8, 20, np.arange(160))
    rows, cols = np.r_[r1, r2 + 120], np.r_[c1, c2 + 120]
    order = photo_order(280, rows, cols)
    assert np.array_equal(np.sort(order), np.arange(280))
    alone = band_measures(_graph(160, r2, c2), photo_order(160, r2, c2))[0]
    assert band_measures(_graph(280, rows, cols), order)[0] == alone


def test_band_measures_count_photos_between_neighbours():
    """Half-bandwidth and envelope of a path 0-1-2 numbered 1, 0, 2: pairs at distance 1 and 2."""
    g = _graph(3, np.array([0, 1, 1, 2]), np.array([1, 0, 2, 1]))
    assert band_measures(g, np.array([1, 0, 2])) == (2, 3)
    assert band_measures(g, np.array([0, 1, 2])) == (1, 2)


def test_structure_band_follows_the_order():
    """``build_structure``'s band (scalar half-bandwidth) is 6 x the photo band + 5 on a 20 x 50 pattern
    realised by points: one point seen by each photo and each neighbour pair."""
    labels = np.random.default_rng(4).permutation(1000)
    rows, cols = _block_pairs(20, 50, labels)
    keep = rows < cols
    cam = np.stack([rows[keep], cols[keep]], axis=1).ravel()
    pt = np.repeat(np.arange(keep.sum()), 2)
    st = build_structure(1000, int(keep.sum()), cam, pt)
    order = np.argsort(st.perm)
    band, _ = band_measures(_graph(1000, rows, cols), order)
    assert st.band is not None and st.band[2] == 6 * band + 5
    assert band <= 43
