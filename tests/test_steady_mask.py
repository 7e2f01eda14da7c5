"""The cycles a walk is judged on away from this host's pauses (demo.steady_mask): a late wake,
a gap, or feedback stale for a pause's length puts the next settle_s aside; one stale cycle,
a reply that missed its cycle by a little, does not."""

from __future__ import annotations

import numpy as np

from exoctl.app.demo import steady_mask

PERIOD_S = 1e-3


def walk(n: int = 5000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.arange(n) * PERIOD_S, np.zeros(n), np.zeros(n, dtype=bool)


def test_a_quiet_walk_is_all_steady() -> None:
    t_s, late_us, stale = walk()
    assert steady_mask(t_s, late_us, stale=stale).all()


def test_isolated_stale_cycles_are_no_pause() -> None:
    t_s, late_us, stale = walk()
    stale[::250] = True  # 20 lone stale cycles, 4 a second: a busy host's
    stale[1001] = True  # two in a row: 2 ms, short of the 3 ms a pause is
    assert steady_mask(t_s, late_us, settle_s=0.5, stale=stale).all()


def test_feedback_stale_for_three_cycles_puts_the_next_settle_aside() -> None:
    t_s, late_us, stale = walk()
    stale[2000:2003] = True
    steady = steady_mask(t_s, late_us, settle_s=0.5, stale=stale)
    assert not steady[2000:2500].any() and steady[:2000].all() and steady[2500:].all()
    assert steady.sum() == 5000 - 500


def test_a_late_wake_and_a_gap_each_put_the_next_settle_aside() -> None:
    t_s, late_us, stale = walk()
    late_us[1000] = 4000.0  # woke 4 ms late
    t_s[3000:] += 0.010  # a 10 ms gap before cycle 3000
    steady = steady_mask(t_s, late_us, settle_s=0.3, stale=stale)
    assert not steady[1000:1300].any() and not steady[3000:3300].any()
    assert steady.sum() == 5000 - 600


def test_no_cycles_is_no_error() -> None:
    empty = np.zeros(0)
    assert steady_mask(empty, empty, stale=np.zeros(0, dtype=bool)).size == 0
