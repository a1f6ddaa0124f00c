"""The compiled loop of :mod:`drivers.chunks`: one call decodes, times and converts a whole
chunk of frames (numba; imported only by an accelerated session).

Per frame, in arrival order: the route of its id, the length check, the signals (the layout
of :class:`drivers.codec.SignalLayout`: one little- or big-endian word, shift, mask, sign,
``raw * scale`` then ``+ offset`` only when the offset is not 0, as the per-frame decoder),
the DBC range check, then :class:`drivers.sample_clock.SampleClock`'s common case (the next
counter, in time) and the device's conversion and checks (the per-frame hooks' formulas,
operation for operation, so that the numbers are the same to the bit; tested against them).

A frame that is not the common case (unknown id, wrong length, a value out of range,
saturation by the values, the first frame of a clock, a counter that is not the next
one, a late frame, a route without a compiled rule) stops the loop *before* it changes any
state: the caller hands that frame and the rest of the chunk to the per-frame path, which
owns every rule. So the loop only ever does what the per-frame path would have done.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# route kinds (``par[r, P_KIND]``)
K_SLOW, K_ENC, K_FXY, K_FZMZ, K_EDDY, K_LVDT, K_LOAD, K_MOTOR, K_HB = range(9)

# route parameters: kind, payload length, number of signals, partner route, constants
P_KIND, P_LENGTH, P_NSIG, P_PARTNER = range(4)
P_C0 = 4
NPAR = P_C0 + 6

# signal table ``sig[r, j, :]``
G_SHIFT, G_LENGTH, G_BIG, G_SIGNED, G_INTEGER, G_SCALE, G_OFFSET, G_MIN, G_MAX = range(9)
NSIGPAR = 9
MAXSIG = 7

# state ``st[r, :]``: the sample clock, then the device's state
S_T_FIRST, S_K, S_LAST_COUNTER, S_LAST_RX, S_PERIOD, S_MODULO, S_NEXT_MAX = range(7)
S_D0 = 7
NSTATE = S_D0 + 6
# encoder: last count (NaN: none yet), total counts
S_ENC_LAST, S_ENC_TOTAL = S_D0, S_D0 + 1
# dynamometer (on the DYN_FZMZ route): the pending DYN_FXY
S_PEND, S_PEND_COUNTER, S_PEND_FX, S_PEND_FY, S_PEND_SAT, S_PEND_OOR = range(S_D0, S_D0 + 6)

# per-route results ``cnt[r, :]``: rows written, frames timed, position and receive time of
# the last frame, the last heartbeat state; frames with a status other than OK, of them those
# with an undefined status (out of range) and SATURATED, and the last such status
C_ROWS, C_FRAMES, C_POS, C_RX, C_HB_STATE, C_BAD, C_BAD_OOR, C_BAD_SAT, C_BAD_LAST = range(9)
NCNT = 9
STATUS_SATURATED, STATUS_MAX_DEFINED = 3, 4  # drivers.base's

NF, NI = 6, 4  # float and integer output columns (``fout[r, column, row]``)


@njit(cache=True)
def decode_chunk(ts, ids, dlc, data, route_of_id, par, sig, st, fout, iout, cnt, ext):  # type: ignore[no-untyped-def]
    """Handle frames from the first on while they are the common case; returns the index of
    the first frame that is not (``len(ts)`` when all were). See the module docstring.

    Then, per route, the extremes of each float column over the rows written:
    ``ext[r, 0, column]`` the least, ``ext[r, 1, column]`` the greatest, both NaN when any
    value is NaN (what a quick look at a batch needs, :meth:`drivers.SampleBatch.extremes`).
    """
    done = _decode(ts, ids, dlc, data, route_of_id, par, sig, st, fout, iout, cnt)
    extremes(fout, cnt, ext)
    return done


@njit(cache=True)
def extremes(fout, cnt, ext):  # type: ignore[no-untyped-def]
    """``ext[r, 0 | 1, column]``: the least and greatest of ``fout[r, column, :rows]`` for
    each route with rows (``cnt[r, C_ROWS]``), both NaN when any value is NaN."""
    for r in range(cnt.shape[0]):
        rows = int(cnt[r, C_ROWS])
        if rows == 0:
            continue
        for c in range(fout.shape[1]):
            lo = hi = fout[r, c, 0]
            nan = False
            for k in range(rows):
                v = fout[r, c, k]
                if v != v:
                    nan = True
                elif v < lo:
                    lo = v
                elif v > hi:
                    hi = v
            if nan:
                lo = hi = math.nan
            ext[r, 0, c] = lo
            ext[r, 1, c] = hi


@njit(cache=True)
def _decode(ts, ids, dlc, data, route_of_id, par, sig, st, fout, iout, cnt):  # type: ignore[no-untyped-def]
    """The loop of :func:`decode_chunk`."""
    n = ts.shape[0]
    nroutes = route_of_id.shape[0]
    cap = fout.shape[2]
    vals = np.empty(MAXSIG)
    for i in range(n):
        fid = ids[i]
        if fid < 0 or fid >= nroutes:
            return i
        r = route_of_id[fid]
        if r < 0:
            return i
        kind = int(par[r, P_KIND])
        if kind == K_SLOW:
            return i
        length = int(par[r, P_LENGTH])
        if dlc[i] != length:
            return i
        le = np.uint64(0)
        be = np.uint64(0)
        for b in range(8):
            le |= np.uint64(data[i, b]) << np.uint64(8 * b)
        for b in range(length):
            be = (be << np.uint64(8)) | np.uint64(data[i, b])
        for j in range(int(par[r, P_NSIG])):
            word = be if sig[r, j, G_BIG] != 0.0 else le
            bits = int(sig[r, j, G_LENGTH])
            raw = np.int64((word >> np.uint64(int(sig[r, j, G_SHIFT])))
                           & np.uint64((1 << bits) - 1))
            if sig[r, j, G_SIGNED] != 0.0 and raw & (1 << (bits - 1)):
                raw -= 1 << bits
            if sig[r, j, G_INTEGER] != 0.0:
                v = float(raw)
            else:
                v = raw * sig[r, j, G_SCALE]
                if sig[r, j, G_OFFSET] != 0.0:
                    v = v + sig[r, j, G_OFFSET]
            if v < sig[r, j, G_MIN] or v > sig[r, j, G_MAX]:
                return i
            vals[j] = v
        rx = ts[i]
        if kind == K_HB:
            cnt[r, C_ROWS] += 1.0
            cnt[r, C_POS] = i
            cnt[r, C_RX] = rx
            cnt[r, C_HB_STATE] = vals[0]
            continue
        # the sample clock's common case: the next counter, in time
        if kind == K_MOTOR:
            ci, si = 5, 3
        elif kind == K_FXY or kind == K_FZMZ:
            ci, si = 4, 3
        elif kind == K_ENC or kind == K_EDDY:
            ci, si = 3, 2
        else:  # K_LVDT, K_LOAD
            ci, si = 2, 1
        if math.isnan(st[r, S_T_FIRST]):
            return i
        counter = int(vals[ci])
        modulo = int(st[r, S_MODULO])
        if (counter - int(st[r, S_LAST_COUNTER])) % modulo != 1:
            return i
        if (rx - st[r, S_LAST_RX]) / st[r, S_PERIOD] > st[r, S_NEXT_MAX]:
            return i
        status = int(vals[si])
        rows = int(cnt[r, C_ROWS])
        if rows >= cap:
            return i
        c = P_C0
        # the device: check first (nothing changes for a frame handed back), then commit
        if kind == K_ENC:
            last = st[r, S_ENC_LAST]
            if math.isnan(last):
                return i
            count = int(vals[0])
            delta = ((count - int(last) + 0x8000) & 0xFFFF) - 0x8000
            total = int(st[r, S_ENC_TOTAL]) + delta
            st[r, S_ENC_TOTAL] = total
            st[r, S_ENC_LAST] = count
            fout[r, 2, rows] = total * par[r, c]
            fout[r, 3, rows] = vals[1]
            iout[r, 1, rows] = status
        elif kind == K_FXY:
            fx = vals[0] / par[r, c]
            fy = vals[1] / par[r, c + 1]
            lim = par[r, c + 2]
            rng = par[r, c + 3]
            if abs(fx) > lim or abs(fy) > lim:
                return i
            if vals[2] != 0.0 or abs(vals[0]) >= rng or abs(vals[1]) >= rng:
                return i
            p = int(par[r, P_PARTNER])
            st[p, S_PEND] = 1.0
            st[p, S_PEND_COUNTER] = counter
            st[p, S_PEND_FX] = fx
            st[p, S_PEND_FY] = fy
            st[p, S_PEND_SAT] = 1.0 if status == STATUS_SATURATED else 0.0
            st[p, S_PEND_OOR] = 0.0
        elif kind == K_FZMZ:
            fz = vals[0] / par[r, c]
            mz = vals[1] / par[r, c + 1]
            rng = par[r, c + 4]
            if fz < par[r, c + 2] or fz > par[r, c + 3]:
                return i
            if vals[2] != 0.0 or abs(vals[0]) >= rng or abs(vals[1]) >= rng:
                return i
            saturated = 1 if status == STATUS_SATURATED else 0
            if st[r, S_PEND] != 0.0 and int(st[r, S_PEND_COUNTER]) == counter:
                fx = st[r, S_PEND_FX]
                fy = st[r, S_PEND_FY]
                if st[r, S_PEND_SAT] != 0.0:
                    saturated = 1
            else:
                fx = math.nan
                fy = math.nan
            st[r, S_PEND] = 0.0
            fout[r, 2, rows] = fx
            fout[r, 3, rows] = fy
            fout[r, 4, rows] = fz
            fout[r, 5, rows] = mz
            iout[r, 1, rows] = saturated
            iout[r, 2, rows] = status
        elif kind == K_EDDY:
            fout[r, 2, rows] = par[r, c] * vals[0] + par[r, c + 1]
            fout[r, 3, rows] = par[r, c + 2] * vals[1] + par[r, c + 3]
            fout[r, 4, rows] = vals[0]
            fout[r, 5, rows] = vals[1]
            iout[r, 1, rows] = status
        elif kind == K_LVDT:
            position = par[r, c] * vals[0] + par[r, c + 1]
            if not (par[r, c + 2] <= position <= par[r, c + 3]):
                return i
            fout[r, 2, rows] = position
            fout[r, 3, rows] = vals[0]
            iout[r, 1, rows] = status
        elif kind == K_LOAD:
            fout[r, 2, rows] = par[r, c] * vals[0] + par[r, c + 1]
            fout[r, 3, rows] = vals[0]
            iout[r, 1, rows] = status
        else:  # K_MOTOR
            fout[r, 2, rows] = vals[0] / par[r, c]
            fout[r, 3, rows] = vals[1]
            iout[r, 1, rows] = int(vals[2])
            iout[r, 2, rows] = status
            iout[r, 3, rows] = int(vals[4])
        k = st[r, S_K] + 1.0
        st[r, S_K] = k
        st[r, S_LAST_COUNTER] = counter
        st[r, S_LAST_RX] = rx
        cnt[r, C_FRAMES] += 1.0
        if status != 0:  # the per-frame hooks' _flag(False, False, status)
            cnt[r, C_BAD] += 1.0
            cnt[r, C_BAD_LAST] = status
            if status > STATUS_MAX_DEFINED:
                cnt[r, C_BAD_OOR] += 1.0
            elif status == STATUS_SATURATED:
                cnt[r, C_BAD_SAT] += 1.0
        cnt[r, C_POS] = i
        cnt[r, C_RX] = rx
        if kind != K_FXY:
            fout[r, 0, rows] = st[r, S_T_FIRST] + k * st[r, S_PERIOD]
            fout[r, 1, rows] = rx
            iout[r, 0, rows] = counter
            cnt[r, C_ROWS] = rows + 1
    return n
