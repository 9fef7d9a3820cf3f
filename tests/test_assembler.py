"""Sample assembly by sequence counter: reordering, duplicates, losses, wrap."""

from __future__ import annotations

import numpy as np

from daq.assembler import ALL, ENC, PL, PR, SampleAssembler


def _feed(a: SampleAssembler, kind: int, seqs) -> None:
    seqs = np.asarray(seqs, dtype=np.int64)
    vals = tuple(seqs.astype(float) + k for k in range(3))
    a.add(kind, seqs & 0xFFFF, vals, seqs.astype(float) * 1e-3)


def test_in_order_complete_samples():
    a = SampleAssembler(window=5)
    for k in (ENC, PR, PL):
        _feed(a, k, range(100))
    s = a.pop_ready(force=True)
    assert len(s) == 100 and (s.present == ALL).all()
    assert np.array_equal(s.values["fn_r"], np.arange(100.0))


def test_reordering_within_window_is_tolerated():
    a = SampleAssembler(window=10)
    order = np.arange(200)
    rng = np.random.default_rng(1)
    for i in range(0, 200, 8):  # shuffle inside blocks of 8
        rng.shuffle(order[i:i + 8])
    for k in (PL, ENC, PR):
        _feed(a, k, order)
    s = a.pop_ready(force=True)
    assert np.array_equal(s.index, np.arange(200)) and (s.present == ALL).all()
    assert a.counts.dropped_samples == 0 and a.counts.duplicates == 0


def test_missing_frames_are_flagged_never_filled():
    a = SampleAssembler(window=3)
    _feed(a, ENC, range(50))
    _feed(a, PR, [i for i in range(50) if i != 20])
    _feed(a, PL, [i for i in range(50) if i not in (30, 31)])
    s = a.pop_ready(force=True)
    assert len(s) == 50
    assert np.isnan(s.values["fn_r"][20]) and np.isnan(s.values["fn_l"][30:32]).all()
    assert s.present[20] == ENC | PL and s.present[30] == ENC | PR
    assert a.counts.missing_frames == {"encoder": 0, "pedal_r": 1, "pedal_l": 2}
    assert a.counts.incomplete_samples == 3


def test_lost_sample_and_duplicates_and_late_frames():
    a = SampleAssembler(window=2)
    keep = [i for i in range(30) if i != 10]
    for k in (ENC, PR, PL):
        _feed(a, k, [i for i in keep if not (k == PR and i == 27)])
    _feed(a, ENC, [28, 29])          # duplicates of already-held frames
    s1 = a.pop_ready()
    assert s1.index[-1] == 29 and s1.present[27] == ENC | PL   # 27 without its right pedal
    _feed(a, PR, [27])               # late: it came after sample 27 went out
    _feed(a, PR, [28])               # a duplicate, though sample 28 has gone out
    s2 = a.pop_ready(force=True)
    idx = np.concatenate([s1.index, s2.index])
    assert np.array_equal(idx, np.arange(30))
    assert a.counts.dropped_samples == 1 and a.counts.duplicates == 3 and a.counts.late == 1


def test_a_duplicate_counts_the_same_however_the_frames_were_sliced():
    """The copy of a sample's last frame, in the slice after the one that completed
    (and emitted) the sample, is a duplicate as it is in the same slice."""
    counts = []
    for split in (False, True):
        a = SampleAssembler(window=5)
        if split:
            for k in (ENC, PR, PL):
                _feed(a, k, range(21))
            assert a.pop_ready().index[-1] == 20
            _feed(a, PL, [20])
            for k in (ENC, PR, PL):
                _feed(a, k, range(21, 40))
        else:
            for k in (ENC, PR):
                _feed(a, k, range(40))
            _feed(a, PL, [*range(21), 20, *range(21, 40)])
        a.pop_ready(force=True)
        counts.append((a.counts.duplicates, a.counts.late))
    assert counts == [(1, 0), (1, 0)]


def test_sequence_counter_wraps_at_65536():
    a = SampleAssembler(window=5)
    start = 65536 - 40
    seqs = np.arange(start, start + 100)
    for k in (ENC, PR, PL):
        for chunk in np.array_split(seqs, 10):
            _feed(a, k, chunk)
    s = a.pop_ready(force=True)
    assert len(s) == 100 and np.array_equal(np.diff(s.index), np.ones(99))


def test_a_sample_cut_by_the_stop_is_not_a_loss():
    a = SampleAssembler(window=20)
    _feed(a, ENC, range(6))
    _feed(a, PR, range(5))
    _feed(a, PL, range(5))
    _feed(a, PL, [2])                       # a duplicate, still counted as one
    s = a.pop_ready(force=True, at_stop=True)
    assert list(s.index) == [0, 1, 2, 3, 4] and (s.present == ALL).all()
    assert a.counts.cut_at_stop == 1 and a.counts.incomplete_samples == 0
    assert a.counts.missing_frames == {"encoder": 0, "pedal_r": 0, "pedal_l": 0}
    # An incomplete sample before the newest is still a loss, stop or not.
    b = SampleAssembler(window=20)
    _feed(b, ENC, range(3))
    _feed(b, PR, [0, 2])
    _feed(b, PL, [0, 2])
    assert len(b.pop_ready(force=True, at_stop=True)) == 3
    assert b.counts.incomplete_samples == 1 and b.counts.cut_at_stop == 0
