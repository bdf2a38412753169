"""The pure stream statistics of `fqlsni check` on synthetic timestamp series."""

import math

import numpy as np
import pytest

from offboard.readiness.stats import (deviation_p99_ms, max_gap_s, percentile, promised_loss,
                                      sequence_loss, stream_stats, tracking_error_m)


def ticks(rate_hz, n, t0=0.0):
    return t0 + np.arange(n) / rate_hz


def test_a_perfect_100hz_stream_has_its_rate_no_jitter_no_dropouts():
    st = stream_stats(ticks(100.0, 500))
    assert st.rate_hz == pytest.approx(100.0)
    assert st.nominal_period_s == pytest.approx(0.01)
    assert st.jitter_p99_ms == pytest.approx(0.0, abs=1e-6)
    assert st.dropped == 0 and st.dropout_fraction == 0.0
    assert st.max_gap_s == pytest.approx(0.01)
    assert st.non_monotonic == 0


def test_a_slow_stream_is_a_rate_problem_not_a_dropout_problem():
    st = stream_stats(ticks(20.0, 100))
    assert st.rate_hz == pytest.approx(20.0)
    assert st.dropped == 0
    assert st.max_gap_s == pytest.approx(0.05)


def test_dropouts_are_counted_against_the_streams_own_period():
    t = ticks(100.0, 900)
    kept = np.delete(t, np.arange(1, 900, 3))  # every third sample lost
    st = stream_stats(kept)
    assert st.dropped == 300
    assert st.dropout_fraction == pytest.approx(1 / 3, abs=0.01)
    assert st.rate_hz == pytest.approx(66.7, abs=0.5)
    assert st.jitter_p99_ms == pytest.approx(0.0, abs=1e-6)  # a dropout is not jitter
    assert st.max_gap_s == pytest.approx(0.02)


def test_period_jitter_is_the_p99_deviation_from_the_tick():
    rng = np.random.default_rng(1)
    t = ticks(100.0, 5000) + rng.normal(0.0, 0.5e-3, 5000)
    st = stream_stats(t)
    # difference of two N(0, 0.5 ms) is N(0, 0.71 ms); its |.| p99 is 2.576 sigma = 1.82 ms
    assert st.jitter_p99_ms == pytest.approx(1.82, rel=0.1)


def test_a_stream_without_a_tick_is_recognised_as_irregular():
    t = np.sort(np.random.default_rng(3).uniform(0.0, 3.0, 300))  # arrivals at random
    st = stream_stats(t)
    assert st.on_tick_fraction < 0.9
    regular = stream_stats(np.delete(ticks(100.0, 300), np.arange(1, 300, 4)))
    assert regular.on_tick_fraction == 1.0


def test_non_monotonic_timestamps_are_counted_and_left_out_of_the_periods():
    t = list(ticks(100.0, 200))
    t[50] = t[49]  # repeated
    t[120] = t[100]  # went back
    st = stream_stats(t)
    assert st.non_monotonic == 2
    assert st.count == 200
    assert st.rate_hz == pytest.approx(99.0, rel=0.01)  # 198 kept samples over 1.99 s


def test_a_stream_that_stops_shows_the_silence_up_to_the_window_end():
    t = ticks(100.0, 100)  # 0 .. 0.99 s
    st = stream_stats(t, window_start_s=0.0, window_end_s=3.0)
    assert st.max_gap_s == pytest.approx(2.01)


def test_empty_and_single_sample_streams_have_no_rate():
    assert math.isnan(stream_stats([]).rate_hz)
    assert stream_stats([]).count == 0
    one = stream_stats([1.0], window_start_s=0.0, window_end_s=2.0)
    assert one.count == 1 and math.isnan(one.rate_hz) and one.max_gap_s == pytest.approx(2.0)


def test_max_gap_includes_the_window_edges():
    assert max_gap_s([1.0, 2.0, 3.0], 0.0, 7.0) == pytest.approx(4.0)
    assert max_gap_s([], 0.0, 5.0) == pytest.approx(5.0)
    assert max_gap_s([3.0, 1.0, 2.0], 0.5, 3.5) == pytest.approx(1.0)


def test_sequence_loss_counts_missing_numbers_across_the_wrap():
    seqs = [(250 + i) % 256 for i in range(20)]
    assert sequence_loss(seqs).lost == 0
    with_gaps = [s for i, s in enumerate(seqs) if i not in (3, 4, 10)]
    s = sequence_loss(with_gaps)
    assert (s.received, s.lost) == (17, 3)
    assert s.loss_fraction == pytest.approx(3 / 20)


def test_duplicates_and_late_packets_are_not_loss():
    s = sequence_loss([1, 2, 2, 3, 5, 4, 6])
    assert s.lost == 1  # 4 was late, not lost: only the step 3 -> 5 counted, once
    assert s.duplicates == 2


def test_sequence_loss_of_summed_senders():
    a = sequence_loss([0, 1, 3])
    b = sequence_loss([10, 12])
    total = a + b
    assert (total.received, total.lost) == (5, 2)
    assert math.isnan(sequence_loss([]).loss_fraction)


def test_tracking_error_interpolates_the_reference_and_ignores_outside_samples():
    ref_t = np.array([0.0, 1.0, 2.0])
    ref = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, -1.0]])
    est_t = np.array([0.5, 1.5, 5.0])
    est = np.array([[0.5, 0.0, 0.0], [1.5, 0.3, -0.5], [9.0, 9.0, 9.0]])
    err = tracking_error_m(ref_t, ref, est_t, est)
    assert err.shape == (2,)
    assert err[0] == pytest.approx(0.0)
    assert err[1] == pytest.approx(0.3)


def test_percentile_of_nothing_is_nan():
    assert math.isnan(percentile([], 50))
    assert percentile([1.0, 2.0, 3.0, float("nan")], 50) == pytest.approx(2.0)


def test_promised_loss_counts_missing_samples_against_the_promised_period():
    t = np.delete(ticks(100.0, 1000), [100, 200, 201, 300, 301, 302])  # holes of 1, 2, 3
    loss = promised_loss(t, 0.01, 1.8)
    assert (loss.holes, loss.missing) == (3, 6)
    assert loss.fraction == pytest.approx(6 / 1000)


def test_stamps_on_a_finer_clock_are_not_losses():
    # PX4: a 125 Hz (8 ms) estimate sampled every 10 ms -> stamps 8 or 16 ms apart
    stamps = np.floor(np.arange(0.0, 10.0, 0.01) / 0.008 + 1e-9) * 0.008
    assert promised_loss(stamps, 0.01, 1.8).missing == 0
    st = stream_stats(stamps)
    assert st.nominal_period_s == pytest.approx(0.008)  # the stamps' own grid, not the promise
    assert (st.period_p1_ms, st.period_p99_ms) == (pytest.approx(8.0), pytest.approx(16.0))


def test_deviation_from_a_given_period():
    assert deviation_p99_ms(ticks(100.0, 500), 0.01) == pytest.approx(0.0, abs=1e-6)
    assert deviation_p99_ms([0.0, 0.013, 0.020, 0.037], 0.01) == pytest.approx(3.0, rel=0.05)
    assert np.isnan(deviation_p99_ms([1.0], 0.01))
