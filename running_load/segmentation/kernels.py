"""The stance detector's per-sample path and its stance completion's helpers, compiled (numba; no ROS import).

Why compiled: the per-sample steps are a few dozen float operations a sample, where the Python
interpreter's overhead per operation dominates; numpy does not help at one sample. :func:`run`
takes a chunk of samples through the input checks, the reorder window, the gravity mean, the
projection on the vertical, the saturation count, the causal low-pass, the adaptive levels and
the hysteresis, and returns to Python only where Python has work: a stance to complete
(``StanceDetector._complete``), a contact rejected as too long (the rhythm), the end of the
warm-up, a backwards time jump (a reset), or an array to grow. The completion's helpers below
replace numpy's per-call overhead on windows of a few hundred samples.

State lives in flat arrays that the detector owns (indices below); ``StanceDetector`` copies the
scalars to and from its attributes around each call, so that the Python code in between (the
completion, the flush) reads and writes attributes. Without numba (``compiled.njit`` then returns
the functions as they are) the same code runs as plain Python, more slowly, with the same results.
"""

from __future__ import annotations

import math

import numpy as np

from running_load.compiled import njit

# ---- events (the kernel's return value: ``r & EV_MASK``; see :func:`run` for the rest of it)
EV_END = 0  # the chunk is consumed
EV_COMPLETE = 1  # call _complete(fs[F_EV_PENDING], fs[F_EV_TNOW]), then resume
EV_JUDGE_NAN = 2  # a contact was too long: _judge_rhythm(nan), then resume
EV_RESET = 3  # the input at ist[I_CURSOR] jumped back in time: reset the stream, then resume there
EV_WARM_DONE = 4  # the warm-up window is full: finish the warm-up, then resume
EV_GROW_REORDER = 5
EV_GROW_WARM = 6
EV_GROW_RING = 7
EV_MASK = 15
#: set in the return value when counters other than received/accepted, ``running`` or the feet changed
RET_SYNC = 16
RET_ACCEPTED_SHIFT = 5
RET_RECEIVED_SHIFT = 33
RET_COUNT_MAX = 1 << 28

# ---- input columns (one row per sample): t, ax, ay, az, qx, qy, qz, qw, wx, wy, wz
IN_COLS = 11

# ---- settings (cs), rebuilt when the settings or the filter design change
C_REORDER_S = 0
C_TIME_JUMP_S = 1
C_GRAVITY_TAU_S = 2
C_USE_ORIENTATION = 3
C_BUFFER_S = 4
C_LEVEL_BLOCK_S = 5
C_MIN_RANGE = 6  # min_range_g * G
C_ON_FRACTION = 7
C_OFF_FRACTION = 8
C_MIN_STEP_S = 9
C_MIN_CONTACT_S = 10
C_DIP_MAX_S = 11
C_COMPLETE_AFTER_S = 12  # to_search_s + settle - lag: the pending stance completes this long after its fall
C_LONG_CONTACT_S = 13  # max_contact_s + td_search_s
C_RUNNING_TIMEOUT_S = 14
C_WARMUP_S = 15
C_N_SECTIONS = 16
C_SOS = 17  # then n_sections rows of (b0, b1, b2, a0, a1, a2), then n_sections rows of sosfilt_zi (2)
C_SIZE = C_SOS + 8 * 6 + 8 * 2  # up to 8 sections

# ---- float state (fs)
F_LAST_T = 0
F_SCALE = 1
F_GX = 2
F_GY = 3
F_GZ = 4
F_GAP_S = 5
F_SATURATION = 6
F_UPX = 7  # the fixed vertical axis (I_HAS_FIXED_UP)
F_UPY = 8
F_UPZ = 9
F_RISE_T = 10
F_FALL_T = 11
F_DIP_T = 12
F_PREV_FV = 13
F_PREV_T = 14
F_LAST_TD = 15
F_LAST_VALID_T = 16
F_GAP_END_T = 17
F_NEWEST_T = 18
F_LV_START = 19
F_LV_LO = 20
F_LV_HI = 21
F_LV_MINS = 22  # 3
F_LV_MAXS = 25  # 3
F_BASE = 28
F_PEAK = 29
F_ZI = 30  # 2 per section, up to 8 sections
F_CUR = 46  # the sample being processed: t, ax, ay, az, qx, qy, qz, qw, wx, wy, wz (raw, unscaled)
F_LOC_F = 57  # its filtered value and levels, kept while Python completes a stance
F_LOC_ON = 58
F_LOC_OFF = 59
F_LOC_MOVING = 60
F_EV_PENDING = 61
F_EV_TNOW = 62
F_SIZE = 63

# ---- integer state (ist)
I_IN_CONTACT = 0
I_OPEN_CLIPPED = 1
I_OPEN_GAP = 2
I_SEEN_FLIGHT = 3
I_OPEN_AFTER_FLIGHT = 4
I_HAS_FIXED_UP = 5
I_WARMED_UP = 6
I_UNITS_REFUSED = 7
I_RUNNING = 8
I_FEET_RESET = 9  # a gap happened: the foot labeller restarts before the next completion
I_N_MINS = 10
I_N_MAXS = 11
I_PHASE = 12  # 0 no sample in progress; 1 start it; 2 after the first completion; 3 after the second; 4 finish
I_REPLAY_POS = 13
I_REPLAY_N = 14
I_ZI_SET = 15
I_CURSOR = 16  # next input row
I_N_REORDER = 17
I_N_WARM = 18
I_RING_START = 19
I_RING_END = 20
I_COUNT = 24  # counter increments since the last call (the order of COUNTERS)
COUNTERS = (
    "samples_received",
    "samples_accepted",
    "dropped_non_finite",
    "dropped_duplicate",
    "dropped_out_of_order",
    "dropped_units_refused",
    "saturated_samples",
    "gaps",
    "stances_aborted_gap",
    "stances_rejected_contact",
)
K_RECEIVED = I_COUNT + 0
K_ACCEPTED = I_COUNT + 1
K_NON_FINITE = I_COUNT + 2
K_DUPLICATE = I_COUNT + 3
K_OUT_OF_ORDER = I_COUNT + 4
K_UNITS_REFUSED = I_COUNT + 5
K_SATURATED = I_COUNT + 6
K_GAPS = I_COUNT + 7
K_ABORTED_GAP = I_COUNT + 8
K_REJECTED_CONTACT = I_COUNT + 9
I_SIZE = I_COUNT + len(COUNTERS)

#: ring buffer columns: t, ax, ay, az, fv, wx, wy, wz (scaled, m/s^2)
RING_COLS = 8


@njit
def _median3(v: np.ndarray, k0: int, n: int) -> float:  # pragma: no cover (compiled)
    # np.median of 1-3 values: the middle one, or the mean of two ((a + b) / 2, as numpy's mean)
    if n == 1:
        return v[k0]
    if n == 2:
        return (v[k0] + v[k0 + 1]) / 2.0
    a, b, c = v[k0], v[k0 + 1], v[k0 + 2]
    lo = min(a, b)
    hi = max(a, b)
    return max(lo, min(hi, c))


@njit
def _push3(fs: np.ndarray, k0: int, ist: np.ndarray, kn: int, x: float) -> None:  # pragma: no cover (compiled)
    # a deque of maxlen 3: the oldest value goes
    n = ist[kn]
    if n < 3:
        fs[k0 + n] = x
        ist[kn] = n + 1
    else:
        fs[k0] = fs[k0 + 1]
        fs[k0 + 1] = fs[k0 + 2]
        fs[k0 + 2] = x


@njit
def refresh_levels(fs: np.ndarray, ist: np.ndarray) -> None:  # pragma: no cover (compiled)
    """The levels: flight baseline max(median(block minima), 0) and stance peak median(block maxima).

    The minimum and maximum of each block (``level_block_s``), median over the last three blocks.
    The baseline is not taken below free fall (0): the dips a rotating pelvis or upper trunk adds
    in flight would lower the hysteresis levels until the flight's bumps cross them.
    """
    m = _median3(fs, F_LV_MINS, ist[I_N_MINS])
    fs[F_BASE] = 0.0 if 0.0 > m else m  # Python's max(m, 0.0)
    fs[F_PEAK] = _median3(fs, F_LV_MAXS, ist[I_N_MAXS])


@njit
def _step(cs: np.ndarray, fs: np.ndarray, ist: np.ndarray, ring: np.ndarray) -> int:  # pragma: no cover (compiled)
    """One accepted sample (``fs[F_CUR:]``) through gravity, projection, low-pass, levels and hysteresis.

    Resumes from phase ``ist[I_PHASE]`` after an event that Python handled.
    """
    phase = ist[I_PHASE]
    ts = fs[F_CUR]
    judge = False
    if phase == 1:
        start = ist[I_RING_START]
        end = ist[I_RING_END]
        cap = ring.shape[0]
        if end == cap:
            live = end - start
            if 2 * live > cap:
                return EV_GROW_RING  # before any change: the sample starts again after the growth
            for k in range(live):
                for c in range(RING_COLS):
                    ring[k, c] = ring[start + k, c]
            start = 0
            end = live
        sc = fs[F_SCALE]
        ax = fs[F_CUR + 1] * sc
        ay = fs[F_CUR + 2] * sc
        az = fs[F_CUR + 3] * sc
        prev_t = fs[F_PREV_T]
        gx = fs[F_GX]
        gy = fs[F_GY]
        gz = fs[F_GZ]
        if not math.isnan(prev_t):
            dt = ts - prev_t
            span = dt  # the time the gravity estimate moves over
            if dt > fs[F_GAP_S]:
                # after a gap one sample stands for no more than a gap's threshold of time: a whole
                # gap's weight would put gravity half-way to the first sample's reading (mid-stance, 2-3 g)
                span = fs[F_GAP_S]
                ist[K_GAPS] += 1
                if ist[I_IN_CONTACT] != 0 or not math.isnan(fs[F_FALL_T]):
                    ist[K_ABORTED_GAP] += 1
                ist[I_IN_CONTACT] = 0
                fs[F_FALL_T] = math.nan
                ist[I_SEEN_FLIGHT] = 0
                fs[F_GAP_END_T] = ts
                ist[I_OPEN_GAP] = 1
                fs[F_LAST_TD] = math.nan
                ist[I_ZI_SET] = 0
                start = end
                ist[I_FEET_RESET] = 1
            alpha = span / cs[C_GRAVITY_TAU_S]
            if not alpha < 1.0:  # Python's min(1.0, alpha)
                alpha = 1.0
            gx += alpha * (ax - gx)
            gy += alpha * (ay - gy)
            gz += alpha * (az - gz)
            fs[F_GX] = gx
            fs[F_GY] = gy
            fs[F_GZ] = gz
        if ist[I_HAS_FIXED_UP] != 0:
            ux = fs[F_UPX]
            uy = fs[F_UPY]
            uz = fs[F_UPZ]
        elif cs[C_USE_ORIENTATION] != 0.0 and not math.isnan(fs[F_CUR + 4]):
            x = fs[F_CUR + 4]
            y = fs[F_CUR + 5]
            z = fs[F_CUR + 6]
            w = fs[F_CUR + 7]
            n = math.sqrt(x * x + y * y + z * z + w * w)
            x, y, z, w = x / n, y / n, z / n, w / n
            ux = 2 * (x * z - w * y)
            uy = 2 * (y * z + w * x)
            uz = 1 - 2 * (x * x + y * y)
        else:
            n = math.sqrt(gx * gx + gy * gy + gz * gz)
            if n == 0.0:
                n = 1.0
            ux = gx / n
            uy = gy / n
            uz = gz / n
        fv = ax * ux + ay * uy + az * uz
        if max(abs(ax), abs(ay), abs(az)) >= fs[F_SATURATION]:
            ist[K_SATURATED] += 1
            if ist[I_IN_CONTACT] != 0:
                ist[I_OPEN_CLIPPED] += 1
        ring[end, 0] = ts
        ring[end, 1] = ax
        ring[end, 2] = ay
        ring[end, 3] = az
        ring[end, 4] = fv
        ring[end, 5] = fs[F_CUR + 8]
        ring[end, 6] = fs[F_CUR + 9]
        ring[end, 7] = fs[F_CUR + 10]
        end += 1
        horizon = ts - cs[C_BUFFER_S]
        while ring[start, 0] < horizon:
            start += 1
        ist[I_RING_START] = start
        ist[I_RING_END] = end
        fs[F_PREV_T] = ts
        # the causal low-pass (sosfilt's transposed direct form II)
        nsec = int(cs[C_N_SECTIONS])
        zi0 = C_SOS + 6 * nsec
        if ist[I_ZI_SET] == 0:
            for k in range(nsec):
                fs[F_ZI + 2 * k] = cs[zi0 + 2 * k] * fv
                fs[F_ZI + 2 * k + 1] = cs[zi0 + 2 * k + 1] * fv
            ist[I_ZI_SET] = 1
        y = fv
        for k in range(nsec):
            r = C_SOS + 6 * k
            out = cs[r] * y + fs[F_ZI + 2 * k]
            fs[F_ZI + 2 * k] = cs[r + 1] * y - cs[r + 4] * out + fs[F_ZI + 2 * k + 1]
            fs[F_ZI + 2 * k + 1] = cs[r + 2] * y - cs[r + 5] * out
            y = out
        f = y
        # the adaptive levels: a block closes after level_block_s
        if math.isnan(fs[F_LV_START]):
            fs[F_LV_START] = ts
        if f < fs[F_LV_LO]:
            fs[F_LV_LO] = f
        if f > fs[F_LV_HI]:
            fs[F_LV_HI] = f
        if ts - fs[F_LV_START] >= cs[C_LEVEL_BLOCK_S]:
            _push3(fs, F_LV_MINS, ist, I_N_MINS, fs[F_LV_LO])
            _push3(fs, F_LV_MAXS, ist, I_N_MAXS, fs[F_LV_HI])
            refresh_levels(fs, ist)
            fs[F_LV_START] = ts
            fs[F_LV_LO] = math.inf
            fs[F_LV_HI] = -math.inf
        base = fs[F_BASE]
        peak = fs[F_PEAK]
        rng = peak - base
        if 1e-9 > rng:  # Python's max(rng, 1e-9)
            rng = 1e-9
        moving = rng >= cs[C_MIN_RANGE]
        on_level = base + cs[C_ON_FRACTION] * rng
        off_level = base + cs[C_OFF_FRACTION] * rng
        fs[F_LOC_F] = f
        fs[F_LOC_ON] = on_level
        fs[F_LOC_OFF] = off_level
        fs[F_LOC_MOVING] = 1.0 if moving else 0.0
        if ist[I_IN_CONTACT] == 0:
            if f < off_level:
                ist[I_SEEN_FLIGHT] = 1
            fall_t = fs[F_FALL_T]
            if not math.isnan(fall_t) and ts - fall_t >= cs[C_COMPLETE_AFTER_S]:
                fs[F_FALL_T] = math.nan
                fs[F_EV_PENDING] = fall_t
                fs[F_EV_TNOW] = ts
                ist[I_PHASE] = 2
                return EV_COMPLETE
            phase = 2
        else:
            if f < off_level:
                if math.isnan(fs[F_DIP_T]):
                    fs[F_DIP_T] = _crossing(fs, ist, ring, off_level, ts, f)
                dip_t = fs[F_DIP_T]
                if dip_t - fs[F_RISE_T] >= cs[C_MIN_CONTACT_S] or ts - dip_t >= cs[C_DIP_MAX_S]:
                    ist[I_IN_CONTACT] = 0
                    fs[F_FALL_T] = dip_t
                    fs[F_DIP_T] = math.nan
            elif not math.isnan(fs[F_DIP_T]):
                fs[F_DIP_T] = math.nan
            elif ts - fs[F_RISE_T] > cs[C_LONG_CONTACT_S]:
                ist[I_IN_CONTACT] = 0
                ist[K_REJECTED_CONTACT] += 1
                judge = True
            phase = 4
    f = fs[F_LOC_F]
    if phase == 2:
        last_td = fs[F_LAST_TD]
        if (
            fs[F_LOC_MOVING] != 0.0
            and f > fs[F_LOC_ON]
            and (math.isnan(last_td) or ts - fs[F_RISE_T] >= cs[C_MIN_STEP_S])
        ):
            fall_t = fs[F_FALL_T]
            if not math.isnan(fall_t):
                # the next contact began before the toe-off search ended: complete the pending one
                fs[F_FALL_T] = math.nan
                fs[F_EV_PENDING] = fall_t
                fs[F_EV_TNOW] = ts
                ist[I_PHASE] = 3
                return EV_COMPLETE
            phase = 3
        else:
            phase = 4
    if phase == 3:
        ist[I_IN_CONTACT] = 1
        fs[F_DIP_T] = math.nan
        fs[F_RISE_T] = _crossing(fs, ist, ring, fs[F_LOC_ON], ts, f)
        ist[I_OPEN_CLIPPED] = 0
        ist[I_OPEN_AFTER_FLIGHT] = ist[I_SEEN_FLIGHT]
    fs[F_PREV_FV] = f
    if ist[I_RUNNING] != 0 and ts - fs[F_LAST_VALID_T] > cs[C_RUNNING_TIMEOUT_S]:
        ist[I_RUNNING] = 0
    ist[I_PHASE] = 0
    return EV_JUDGE_NAN if judge else EV_END


@njit
def _crossing(
    fs: np.ndarray, ist: np.ndarray, ring: np.ndarray, level: float, t_now: float, f_now: float
) -> float:  # pragma: no cover (compiled)
    """The stamp at which the filtered signal crossed ``level``, between the previous sample and this one."""
    f0 = fs[F_PREV_FV]
    end = ist[I_RING_END]
    if not math.isfinite(f0) or end - ist[I_RING_START] < 2:
        return t_now
    if f_now == f0:
        return t_now
    t0 = ring[end - 2, 0]
    w = (level - f0) / (f_now - f0)
    if 0.0 > w:  # min(max(w, 0.0), 1.0) as Python evaluates it
        w = 0.0
    if 1.0 < w:
        w = 1.0
    return t0 + w * (t_now - t0)


@njit
def run(
    x: np.ndarray,
    i0: int,
    has_q: bool,
    has_w: bool,
    cs: np.ndarray,
    fs: np.ndarray,
    ist: np.ndarray,
    ring: np.ndarray,
    reorder: np.ndarray,
    warm: np.ndarray,
) -> int:  # pragma: no cover (compiled)
    """:func:`feed`, its event and the counts in one integer.

    Why one integer: reading the counts out of ``ist`` after every call would be a per-sample cost
    of the live node.

    ``event | RET_SYNC? | accepted << RET_ACCEPTED_SHIFT | received << RET_RECEIVED_SHIFT``:
    the samples received and accepted during the call (taken out of ``ist``); ``RET_SYNC`` when
    anything else Python mirrors changed (the other counts, ``running``, a gap's feet reset), or
    when the counts are too large to pack (then they stay in ``ist``).
    """
    running = ist[I_RUNNING]
    code = feed(x, i0, has_q, has_w, cs, fs, ist, ring, reorder, warm)
    sync = ist[I_RUNNING] != running or ist[I_FEET_RESET] != 0
    for k in range(K_NON_FINITE, I_SIZE):
        if ist[k] != 0:
            sync = True
    received = ist[K_RECEIVED]
    accepted = ist[K_ACCEPTED]
    if received >= RET_COUNT_MAX or accepted >= RET_COUNT_MAX:
        return code | RET_SYNC
    ist[K_RECEIVED] = 0
    ist[K_ACCEPTED] = 0
    return code | (RET_SYNC if sync else 0) | (accepted << RET_ACCEPTED_SHIFT) | (received << RET_RECEIVED_SHIFT)


@njit
def feed(
    x: np.ndarray,
    i0: int,
    has_q: bool,
    has_w: bool,
    cs: np.ndarray,
    fs: np.ndarray,
    ist: np.ndarray,
    ring: np.ndarray,
    reorder: np.ndarray,
    warm: np.ndarray,
) -> int:  # pragma: no cover (compiled)
    """Feed the rows of ``x`` from ``i0`` on; stop at the first event Python must handle.

    The order: a sample in progress is finished first, then the warm-up
    samples are processed, then every sample the reorder window releases, then the next input.
    ``ist[I_CURSOR]`` is the next row to feed when it returns; ``has_q``, ``has_w``: the
    orientation and angular velocity columns hold data.
    """
    n = x.shape[0]
    ist[I_CURSOR] = i0
    while True:
        if ist[I_PHASE] != 0:
            code = _step(cs, fs, ist, ring)
            if code != EV_END:
                return code
            continue
        if ist[I_REPLAY_POS] < ist[I_REPLAY_N]:
            k = ist[I_REPLAY_POS]
            for c in range(IN_COLS):
                fs[F_CUR + c] = warm[k, c]
            ist[I_REPLAY_POS] = k + 1
            if k + 1 == ist[I_REPLAY_N]:
                ist[I_REPLAY_POS] = 0
                ist[I_REPLAY_N] = 0
            ist[I_PHASE] = 1
            continue
        nre = ist[I_N_REORDER]
        if nre > 0 and reorder[0, 0] <= fs[F_NEWEST_T] - cs[C_REORDER_S]:
            warming = ist[I_WARMED_UP] == 0 and ist[I_UNITS_REFUSED] == 0
            if warming and ist[I_N_WARM] == warm.shape[0]:
                return EV_GROW_WARM
            for c in range(IN_COLS):
                fs[F_CUR + c] = reorder[0, c]
            for k in range(nre - 1):
                for c in range(IN_COLS):
                    reorder[k, c] = reorder[k + 1, c]
            ist[I_N_REORDER] = nre - 1
            # StanceDetector._release
            ts = fs[F_CUR]
            fs[F_LAST_T] = ts
            if ist[I_UNITS_REFUSED] != 0:
                ist[K_UNITS_REFUSED] += 1
                continue
            ist[K_ACCEPTED] += 1
            if warming:
                nw = ist[I_N_WARM]
                for c in range(IN_COLS):
                    warm[nw, c] = fs[F_CUR + c]
                ist[I_N_WARM] = nw + 1
                if ts - warm[0, 0] >= cs[C_WARMUP_S]:
                    return EV_WARM_DONE
                continue
            ist[I_PHASE] = 1
            continue
        i = ist[I_CURSOR]
        if i >= n:
            return EV_END
        if nre == reorder.shape[0]:
            return EV_GROW_REORDER
        t = x[i, 0]
        ax = x[i, 1]
        ay = x[i, 2]
        az = x[i, 3]
        if not (math.isfinite(t) and math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
            ist[K_RECEIVED] += 1
            ist[K_NON_FINITE] += 1
            ist[I_CURSOR] = i + 1
            continue
        if t < fs[F_NEWEST_T] - cs[C_TIME_JUMP_S]:
            return EV_RESET  # looped replay, /clock reset: Python resets, then this row comes again
        ist[K_RECEIVED] += 1
        ist[I_CURSOR] = i + 1
        if t <= fs[F_LAST_T]:
            if t == fs[F_LAST_T]:
                ist[K_DUPLICATE] += 1
            else:
                ist[K_OUT_OF_ORDER] += 1
            continue
        held = False
        for k in range(nre):
            if reorder[k, 0] == t:
                held = True
                break
        if held:
            ist[K_DUPLICATE] += 1
            continue
        # insert in time order (stamps are unique here): usually at the end
        p = nre
        while p > 0 and reorder[p - 1, 0] > t:
            for c in range(IN_COLS):
                reorder[p, c] = reorder[p - 1, c]
            p -= 1
        reorder[p, 0] = t
        reorder[p, 1] = ax
        reorder[p, 2] = ay
        reorder[p, 3] = az
        q_ok = has_q
        if has_q:
            for c in range(4, 8):
                if not math.isfinite(x[i, c]):
                    q_ok = False
        for c in range(4, 8):
            reorder[p, c] = x[i, c] if q_ok else math.nan
        w_ok = has_w
        if has_w:
            for c in range(8, 11):
                if not math.isfinite(x[i, c]):
                    w_ok = False
        for c in range(8, 11):
            reorder[p, c] = x[i, c] if w_ok else math.nan
        ist[I_N_REORDER] = nre + 1
        if t > fs[F_NEWEST_T]:
            fs[F_NEWEST_T] = t


class KernelState:
    """The arrays of one detector's kernel, and what the Python code reads of them.

    The samples of the last ``buffer_s`` (``len``, :meth:`window_since`) and the adaptive levels
    (:meth:`seed`, :meth:`levels`).
    """

    def __init__(self) -> None:
        self.cs = np.zeros(C_SIZE)
        self.fs = np.full(F_SIZE, math.nan)
        self.ist = np.zeros(I_SIZE, dtype=np.int64)
        # preallocated, doubled when full (3 s of 500 Hz is 1500 rows)
        self.ring = np.zeros((4096, RING_COLS))
        self.reorder = np.zeros((16, IN_COLS))
        self.warm = np.zeros((1024, IN_COLS))
        self.settings: object = None  # the settings ``cs`` was built for
        fs = self.fs
        fs[F_NEWEST_T] = -math.inf
        fs[F_LV_LO] = math.inf
        fs[F_LV_HI] = -math.inf

    def grow(self, event: int) -> None:
        """Double the array an ``EV_GROW_*`` event names, keeping its rows."""
        if event == EV_GROW_RING:
            start, end = int(self.ist[I_RING_START]), int(self.ist[I_RING_END])
            ring = np.zeros((2 * self.ring.shape[0], RING_COLS))
            ring[: end - start] = self.ring[start:end]
            self.ring = ring
            self.ist[I_RING_START], self.ist[I_RING_END] = 0, end - start
        elif event == EV_GROW_REORDER:
            self.reorder = np.concatenate([self.reorder, np.zeros_like(self.reorder)])
        elif event == EV_GROW_WARM:
            self.warm = np.concatenate([self.warm, np.zeros_like(self.warm)])

    def __len__(self) -> int:
        """Samples in the ring buffer."""
        return int(self.ist[I_RING_END] - self.ist[I_RING_START])

    def window_since(self, lo_t: float) -> np.ndarray:
        """The buffered rows with ``t >= lo_t``, oldest first, as a new (n, 8) array."""
        live = self.ring[int(self.ist[I_RING_START]) : int(self.ist[I_RING_END])]
        return live[int(np.searchsorted(live[:, 0], lo_t, side="left")) :].copy()

    def seed(self, low: float, high: float) -> None:
        """Levels before the first block ends (the warm-up's percentiles)."""
        self.fs[F_LV_MINS + self.ist[I_N_MINS]] = low  # seeded once, on an empty history
        self.fs[F_LV_MAXS + self.ist[I_N_MAXS]] = high
        self.ist[I_N_MINS] += 1
        self.ist[I_N_MAXS] += 1
        refresh_levels(self.fs, self.ist)

    def levels(self) -> tuple[float, float]:
        """``(baseline, peak)``."""
        return float(self.fs[F_BASE]), float(self.fs[F_PEAK])


# ------------------------------------------------------------------------------------------
# Stance completion helpers (``StanceDetector._complete`` and :mod:`.events`, once a stance).


@njit
def free_fall_edges(
    t: np.ndarray,
    f: np.ndarray,
    rise_t: float,
    fall_t: float,
    before_s: float,
    after_s: float,
    fraction: float,
    to_fraction: float,
) -> tuple[float, float]:  # pragma: no cover (compiled)
    """Touch-down and toe-off from the stance's loading and unloading edges (NaN where absent).

    In flight the body falls freely, so the specific force of any trunk point is close to zero
    whatever the mounting; in stance it carries the ground reaction force. Each edge's tangent at
    its steepest point (the slope as ``np.gradient(f, t)``) is extrapolated to that free-fall
    zero. A zero-phase low-pass keeps a linear edge linear, so the tangent's foot does not move
    with the filter's cut-off, and the steepest point of the main edge ignores the flight-phase
    bumps of a rotating pelvis, which low crossings and AP extrema mistake for contact. The
    loading edge is the first rise through ``fraction`` of the stance's peak within
    ``[rise_t - before_s, fall_t]`` (an impact transient, where there is one), the unloading edge
    the last fall through ``to_fraction`` of it before ``fall_t + after_s``. A tangent's foot must
    lie within one edge's length of its steepest point (a flat edge is no edge).
    """
    n = t.shape[0]
    nan = math.nan
    peak = -math.inf
    seen = False
    for i in range(n):
        if t[i] >= rise_t and t[i] <= fall_t:
            v = f[i]
            if v != v:
                peak = v  # np.max propagates NaN
                seen = True
                break
            if not seen or v > peak:
                peak = v
            seen = True
    if not seen:
        return nan, nan
    # np.gradient's spacing: uniform when every difference equals the first
    uniform = True
    dx0 = t[1] - t[0]
    for i in range(1, n - 1):
        if t[i + 1] - t[i] != dx0:
            uniform = False
            break
    td = nan
    to = nan
    level = fraction * peak
    lo_t = rise_t - before_s
    first = -1
    for m in range(1, n):
        if t[m] >= lo_t and t[m] <= fall_t and f[m - 1] <= level and f[m] > level:
            first = m
            break
    if first >= 0:
        i = first
        j = i
        while j + 1 < n and f[j + 1] >= f[j]:
            j += 1
        lo = max(i - 2, 0)
        k = lo
        best = _gradient_at(t, f, lo, uniform, dx0)
        if best == best:
            for q in range(lo + 1, j + 1):
                g = _gradient_at(t, f, q, uniform, dx0)
                if g != g:
                    k = q  # np.argmax stops at the first NaN
                    best = g
                    break
                if g > best:
                    k = q
                    best = g
        if best > 0:
            fk = f[k]
            td = t[k] - (0.0 if 0.0 > fk else fk) / best
    level = to_fraction * peak
    hi_t = fall_t + after_s
    last = -1
    for m in range(n - 1, 0, -1):
        if t[m] >= rise_t and t[m] <= hi_t and f[m - 1] > level and f[m] <= level:
            last = m
            break
    if last >= 0:
        i = last
        j = i
        while j - 1 >= 0 and f[j - 1] >= f[j]:
            j -= 1
        hi = min(i + 2, n)
        k = j
        best = _gradient_at(t, f, j, uniform, dx0)
        if best == best:
            for q in range(j + 1, hi):
                g = _gradient_at(t, f, q, uniform, dx0)
                if g != g:
                    k = q
                    best = g
                    break
                if g < best:
                    k = q
                    best = g
        if best < 0:
            fk = f[k]
            to = t[k] - (0.0 if 0.0 > fk else fk) / best
    if td == td and not (t[0] <= td and td >= rise_t - 2 * before_s):
        td = nan
    if to == to and not (to <= fall_t + 2 * after_s):
        to = nan
    return td, to


@njit
def _gradient_at(
    t: np.ndarray, f: np.ndarray, i: int, uniform: bool, dx0: float
) -> float:  # pragma: no cover (compiled)
    """``np.gradient(f, t)[i]`` (edge order 1)."""
    n = t.shape[0]
    if i == 0:
        return (f[1] - f[0]) / (dx0 if uniform else t[1] - t[0])
    if i == n - 1:
        return (f[n - 1] - f[n - 2]) / (dx0 if uniform else t[n - 1] - t[n - 2])
    if uniform:
        return (f[i + 1] - f[i - 1]) / (2.0 * dx0)
    dx1 = t[i] - t[i - 1]
    dx2 = t[i + 1] - t[i]
    a = -(dx2) / (dx1 * (dx1 + dx2))
    b = (dx2 - dx1) / (dx1 * dx2)
    c = dx1 / (dx2 * (dx1 + dx2))
    return a * f[i - 1] + b * f[i] + c * f[i + 1]


@njit
def extremum(
    t: np.ndarray, x: np.ndarray, lo: float, hi: float, maximum: bool, allow_edge: bool
) -> float:  # pragma: no cover (compiled)
    """Stamp of the extremum of ``x`` in ``[lo, hi]``, refined by a parabola when interior.

    At the window's edge: the edge stamp when ``allow_edge`` (the cue lies at or beyond the search
    limit, which bounds the error), else NaN (the cue is absent). NaN for fewer than 3 samples.
    """
    n = t.shape[0]
    count = 0
    j = -1
    best = 0.0
    first = -1
    last = -1
    stop = False
    for i in range(n):
        if t[i] >= lo and t[i] <= hi:
            y = x[i] if maximum else -x[i]
            if not stop and (count == 0 or y > best or y != y):
                j = i
                best = y
                stop = y != y  # np.argmax stops at the first NaN
            if count == 0:
                first = i
            count += 1
            last = i
    if count < 3:
        return math.nan
    if j == first or j == last:
        return t[j] if allow_edge else math.nan
    if maximum:
        y0, y1, y2 = x[j - 1], x[j], x[j + 1]
    else:
        y0, y1, y2 = -x[j - 1], -x[j], -x[j + 1]
    den = y0 - 2 * y1 + y2
    off = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    off = -1.0 if -1.0 > off else off
    off = 1.0 if 1.0 < off else off
    step = t[j + 1] - t[j] if off > 0 else t[j] - t[j - 1]
    return t[j] + off * step


@njit
def _level_crossing(t0: float, t1: float, f0: float, f1: float, level: float) -> float:  # pragma: no cover (compiled)
    """:func:`running_load.signal.filters.level_crossing`."""
    if f1 == f0:
        return t1
    w = (level - f0) / (f1 - f0)
    w = 0.0 if 0.0 > w else w
    w = 1.0 if 1.0 < w else w
    return t0 + w * (t1 - t0)


@njit
def last_crossing_before(
    t: np.ndarray, f: np.ndarray, level: float, before: float, not_before: float, rising: bool, default: float
) -> float:  # pragma: no cover (compiled)
    """Last crossing of ``level`` (upward when ``rising``, else downward) in ``[not_before, before]``.

    ``default`` where there is none.
    """
    for k in range(t.shape[0] - 1, 0, -1):
        if t[k] <= before and t[k] >= not_before:
            if (f[k - 1] <= level and level < f[k]) if rising else (f[k - 1] > level and level >= f[k]):
                return _level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
    return default


@njit
def free_fall_level(
    t: np.ndarray, f: np.ndarray, rise_t: float, fall_t: float, after_s: float, level: float
) -> float:  # pragma: no cover (compiled)
    """The first fall of ``f`` through ``level`` after its peak in ``[rise_t, fall_t]``; NaN if none.

    The fall must come before ``fall_t + after_s``.
    """
    n = t.shape[0]
    ip = -1
    for i in range(n):
        if t[i] >= rise_t and t[i] <= fall_t:
            v = f[i]
            if v != v:
                return math.nan  # np.argmax stops at the first NaN: no cue after it
            if ip < 0 or v > f[ip]:
                ip = i
    if ip < 0:
        return math.nan
    hi = fall_t + after_s
    for k in range(ip + 1, n):
        if t[k] > hi:
            break
        if f[k - 1] > level and level >= f[k]:
            return _level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
    return math.nan


@njit
def first_crossing_after(
    t: np.ndarray, f: np.ndarray, level: float, after: float, not_after: float
) -> float:  # pragma: no cover (compiled)
    """First downward crossing of ``level`` in ``[after, not_after]``.

    ``not_after`` where there is none, NaN without samples there.
    """
    any_in = False
    for k in range(t.shape[0]):
        if t[k] >= after and t[k] <= not_after:
            any_in = True
            if k > 0 and f[k - 1] > level and level >= f[k]:
                return _level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
    return not_after if any_in else math.nan


@njit
def _mean(a: np.ndarray) -> float:  # pragma: no cover (compiled)
    """The mean of a 1-D float64 array."""
    total = 0.0
    for v in a:
        total += v
    return total / a.shape[0]


@njit
def vertical_excursion(
    t: np.ndarray, f: np.ndarray, start_s: float, stop_s: float, gravity: float
) -> float:  # pragma: no cover (compiled)
    """Vertical excursion (m, max - min) over one step ``[start_s, stop_s)`` from the vertical specific force ``f``.

    The vertical acceleration (specific force - ``gravity``) is integrated twice on a 1 kHz grid.
    Over a step of steady running velocity and height return to where they were, so the drift is
    removed per step: the step's mean acceleration (a sensor offset, a tilt) before the first
    integration, its mean velocity before the second. Where the samples end before ``stop_s`` the
    rest is taken as flight (ballistic: zero specific force). NaN when the samples do not cover
    the step's start.
    """
    span = stop_s - start_s
    if not (span == span and abs(span) != math.inf and span > 0) or t.shape[0] < 4 or t[0] > start_s + 0.005:
        return math.nan
    for v in f:
        if not (v == v and abs(v) != math.inf):
            return math.nan
    n = max(int(round(span * 1000.0)), 8)
    dt = span / n
    grid = start_s + np.arange(n) * dt
    spec = np.interp(grid, t, f)
    t_last = t[t.shape[0] - 1]
    acc = np.empty(n)
    for i in range(n):
        acc[i] = (spec[i] if grid[i] <= t_last else 0.0) - gravity
    m = _mean(acc)
    for i in range(n):
        acc[i] -= m
    vel = np.empty(n)
    s = 0.0
    for i in range(n):
        s = acc[i] if i == 0 else s + acc[i]
        vel[i] = s * dt
    m = _mean(vel)
    for i in range(n):
        vel[i] -= m
    s = 0.0
    hi = -math.inf
    lo = math.inf
    for i in range(n):
        s = vel[i] if i == 0 else s + vel[i]
        p = s * dt
        if p > hi:
            hi = p
        if p < lo:
            lo = p
    return hi - lo


@njit
def half_means(
    t: np.ndarray, h: np.ndarray, td: float, to: float
) -> tuple[bool, float, float, float]:  # pragma: no cover (compiled)
    """The mean of the second half's rows of ``h`` minus the first half's, ``[td, to]`` (False: a half is empty)."""
    mid = 0.5 * (td + to)
    a0 = a1 = a2 = 0.0
    b0 = b1 = b2 = 0.0
    na = nb = 0
    for i in range(t.shape[0]):
        ti = t[i]
        if ti >= td and ti < mid:
            a0 += h[i, 0]
            a1 += h[i, 1]
            a2 += h[i, 2]
            na += 1
        if ti >= mid and ti <= to:
            b0 += h[i, 0]
            b1 += h[i, 1]
            b2 += h[i, 2]
            nb += 1
    if na == 0 or nb == 0:
        return False, 0.0, 0.0, 0.0
    return True, b0 / nb - a0 / na, b1 / nb - a1 / na, b2 / nb - a2 / na


@njit
def stance_means(
    t: np.ndarray, w: np.ndarray, td: float, to: float
) -> tuple[int, bool, float, float, float]:  # pragma: no cover (compiled)
    """The stance rows of the gyro ``[td, to]``: their count, whether any reads non-zero (NaN does), their mean."""
    w0 = w1 = w2 = 0.0
    n = 0
    nonzero = False
    for i in range(t.shape[0]):
        if t[i] >= td and t[i] <= to:
            w0 += w[i, 0]
            w1 += w[i, 1]
            w2 += w[i, 2]
            if w[i, 0] != 0.0 or w[i, 1] != 0.0 or w[i, 2] != 0.0:
                nonzero = True
            n += 1
    if n == 0:
        return 0, False, 0.0, 0.0, 0.0
    return n, nonzero, w0 / n, w1 / n, w2 / n


@njit
def stance_window(
    t: np.ndarray, lo: float, hi: float, rate: float
) -> tuple[int, int, int]:  # pragma: no cover (compiled)
    """The stance window's rows ``lo <= t <= hi`` of an ascending ``t`` as ``[i0, i1)``, and its irregular steps.

    An irregular step: ``abs(dt * rate - 1.0) > 0.2`` between consecutive window samples (the
    stance's ``IRREGULAR_RATE`` flag).
    """
    i0 = -1
    i1 = -1
    count = 0
    irregular = 0
    prev = 0.0
    for i in range(t.shape[0]):
        if t[i] >= lo and t[i] <= hi:
            if i0 < 0:
                i0 = i
            else:
                if abs((t[i] - prev) * rate - 1.0) > 0.2:
                    irregular += 1
            prev = t[i]
            count += 1
            i1 = i + 1
    if count == 0:
        return 0, 0, 0
    return i0, i1, irregular


__all__ = [
    "KernelState",
    "extremum",
    "first_crossing_after",
    "free_fall_edges",
    "half_means",
    "last_crossing_before",
    "refresh_levels",
    "run",
    "stance_means",
    "stance_window",
    "vertical_excursion",
]
