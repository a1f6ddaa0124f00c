"""The compiled writing of sample batches (numba; imported when the first batch is written):
the rows of a ``drivers.SampleBatch`` (as :meth:`drivers.SampleBatch.from_rows` holds them: a
float64 and an int64 matrix) as the JSON bytes of :class:`rig.recording.schema.SampleEncoder`'s
format (:func:`encode_rows`), their ``log_time`` (:func:`log_times_ns`) and the MCAP Message
records of :class:`rig.recording.chunks._ChunkAppender` (:func:`pack_messages`).

The Python path stays the one definition of the format: this reproduces, byte for byte,
``(formats % row).encode()`` for the four conversions the format uses:

- ``%.9f`` (times): ``|x| < 2**32``; the value times 1e9 is rounded, correctly, from the
  exact binary value with 128-bit integer arithmetic (round half to even on exact ties, as
  Python's ``%`` does), the sign kept (``-0.000000000`` for -0.0 or a tiny negative);
- ``%.12g`` (other floats): ``2**-49 <= |x| < 2**53`` (2**-49 is 1.8e-15), 0.0 and -0.0:
  12 significant digits rounded the same way, the decimal exponent decided after rounding,
  the fixed form for exponents -4 to 11 and the exponent form (``1e-05``, ``1.5e+12``)
  otherwise, trailing zeros and a trailing point stripped;
- ``%d`` (int64, all of it) and the bool literals ``true``/``false`` (an integer row, not 0).

A row with a value outside these ranges (a NaN, an infinity, a subnormal, ...) is not written:
the kernel marks it and the caller encodes it in Python (:meth:`SampleEncoder.encode`), which
owns every rule.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: field conversions (``spec[k]``)
SPEC_TIME, SPEC_FLOAT, SPEC_INT, SPEC_BOOL = range(4)
#: the most bytes one converted field takes (``-9223372036854775808``: 20)
FIELD_MAX = 24
#: the Message record's header: opcode, length, channel, sequence, log and publish time
HEADER_SIZE = 31

# %.9f: |x| < 2**32 (|x| * 1e9 < 2**62); %.12g: 2**-49 <= |x| < 2**53 (the scale 10**k,
# k = 11 - exponent <= 26, is 5**k * 2**k with 5**k < 2**64; below 2**53, x is m / 2**j)

_POW5 = np.array([5**k for k in range(28)], dtype=np.uint64)
_POW10 = np.array([10**k for k in range(20)], dtype=np.uint64)
_POW10F_ZERO = 20
_POW10F = np.array([10.0**k for k in range(-_POW10F_ZERO, 25)])  # nearest doubles
_PAIRS = np.frombuffer(b"".join(b"%02d" % k for k in range(100)), dtype=np.uint8).copy()
_FRACTION = np.uint64(2**52 - 1)
_HIDDEN = np.uint64(2**52)
_TRUE = np.frombuffer(b"true", dtype=np.uint8).copy()
_FALSE = np.frombuffer(b"false", dtype=np.uint8).copy()


@njit(cache=True, inline="always")
def _mul128(a, b):  # type: ignore[no-untyped-def]
    """``a * b`` (uint64) as ``(high, low)`` 64-bit words."""
    m = np.uint64(0xFFFFFFFF)
    s = np.uint64(32)
    a_lo = a & m
    a_hi = a >> s
    b_lo = b & m
    b_hi = b >> s
    p0 = a_lo * b_lo
    p1 = a_lo * b_hi
    p2 = a_hi * b_lo
    p3 = a_hi * b_hi
    mid = (p0 >> s) + (p1 & m) + (p2 & m)
    lo = (p0 & m) | (mid << s)
    hi = p3 + (p1 >> s) + (p2 >> s) + (mid >> s)
    return hi, lo


@njit(cache=True, inline="always")
def _round_shift(hi, lo, s):  # type: ignore[no-untyped-def]
    """``(hi * 2**64 + lo) / 2**s`` rounded half to even, ``1 <= s <= 127`` (the quotient
    must fit 64 bits)."""
    one = np.uint64(1)
    zero = np.uint64(0)
    if s >= 64:
        t = np.uint64(s - 64)
        q = hi >> t
        if s == 64:
            rh = zero
            hh = zero
            hl = one << np.uint64(63)
        else:
            rh = hi & ((one << t) - one)
            hh = one << np.uint64(s - 65)
            hl = zero
        rl = lo
    else:
        su = np.uint64(s)
        q = (lo >> su) | (hi << np.uint64(64 - s))
        rh = zero
        rl = lo & ((one << su) - one)
        hh = zero
        hl = one << np.uint64(s - 1)
    if rh > hh or (rh == hh and (rl > hl or (rl == hl and (q & one) == one))):
        q += one
    return q


@njit(cache=True, inline="always")
def _put_digits(v, n, out, pos):  # type: ignore[no-untyped-def]
    """The ``n`` last decimal digits of ``v`` (uint64) at ``out[pos:]``, two at a time; the
    new end."""
    hundred = np.uint64(100)
    end = pos + n
    k = end
    while k - pos >= 2:
        q = v // hundred
        r = 2 * np.int64(v - q * hundred)
        out[k - 1] = _PAIRS[r + 1]
        out[k - 2] = _PAIRS[r]
        k -= 2
        v = q
    if k > pos:
        out[pos] = np.uint8(48 + np.int64(v % np.uint64(10)))
    return end


@njit(cache=True, inline="always")
def _n_digits(v):  # type: ignore[no-untyped-def]
    n = 1
    while n < 20 and v >= _POW10[n]:
        n += 1
    return n


@njit(cache=True, inline="always")
def _put_uint(v, out, pos):  # type: ignore[no-untyped-def]
    return _put_digits(v, _n_digits(v), out, pos)


@njit(cache=True, inline="always")
def put_int(v, out, pos):  # type: ignore[no-untyped-def]
    """``'%d' % v`` (int64) at ``out[pos:]``; the new end."""
    if v < 0:
        out[pos] = 45  # '-'
        pos += 1
        u = np.uint64(-(v + 1)) + np.uint64(1)
    else:
        u = np.uint64(v)
    return _put_uint(u, out, pos)


@njit(cache=True, inline="always")
def put_fixed9(bits, out, pos):  # type: ignore[no-untyped-def]
    """``'%.9f' % x`` at ``out[pos:]``, ``x`` given by its IEEE bits (uint64); the new end, or
    -1 when ``|x| < 2**32`` is not so."""
    biased = np.int64((bits >> np.uint64(52)) & np.uint64(0x7FF))
    if biased >= 1023 + 32:
        return -1
    if bits >> np.uint64(63):
        out[pos] = 45
        pos += 1
    n = np.uint64(0)
    if biased > 0:  # a subnormal is 0 to 9 decimals
        m = (bits & _FRACTION) | _HIDDEN
        hi, lo = _mul128(m, _POW5[9])  # x * 10**9 == m * 5**9 * 2**(e2 + 9)
        s = -(biased - 1075 + 9)  # >= 12 below 2**32
        if s < 75:  # else m * 5**9 < 2**74 <= half of 2**s: 0
            n = _round_shift(hi, lo, s)
    billion = np.uint64(1000000000)
    q = n // billion
    pos = _put_digits(q, _n_digits(q), out, pos)
    out[pos] = 46  # '.'
    return _put_digits(n - q * billion, 9, out, pos + 1)


@njit(cache=True, inline="always")
def put_g12(x, bits, out, pos):  # type: ignore[no-untyped-def]
    """``'%.12g' % x`` at ``out[pos:]`` (``bits``: x's IEEE bits); the new end, or -1 when x
    is not 0.0, -0.0 or ``2**-49 <= |x| < 2**53``."""
    biased = np.int64((bits >> np.uint64(52)) & np.uint64(0x7FF))
    negative = (bits >> np.uint64(63)) != 0
    if biased == 0 and (bits & _FRACTION) == 0:
        if negative:
            out[pos] = 45
            pos += 1
        out[pos] = 48
        return pos + 1
    if biased < 1023 - 49 or biased >= 1023 + 53:
        return -1
    m = (bits & _FRACTION) | _HIDDEN
    e2 = biased - 1075
    # the decimal exponent: floor(log10(2**(e2 + 52))) or one more (compared with a power
    # of ten: a close call is settled by the digits below)
    exp10 = ((e2 + 52) * 78913) >> 18
    if abs(x) >= _POW10F[exp10 + 1 + _POW10F_ZERO]:
        exp10 += 1
    d = np.uint64(0)
    found = False
    one = np.uint64(1)
    for _ in range(4):
        k = 11 - exp10  # d = round(x * 10**k), 10**11 <= d < 10**12
        if k >= 0:
            if k > 27:
                return -1
            hi, lo = _mul128(m, _POW5[k])  # x * 10**k == m * 5**k * 2**(e2 + k)
            s = -(e2 + k)
            if s < 1 or s > 127:
                return -1
            d = _round_shift(hi, lo, s)
        else:
            j = -k  # x / 10**j == m / (5**j * 2**(j - e2)), e2 <= 0 below 2**53
            sh = j - e2
            if j > 19 or sh > 40:
                return -1
            den = _POW5[j] << np.uint64(sh)
            d = m // den
            r = m - d * den
            if r + r > den or (r + r == den and (d & one) == one):
                d += one
        if d >= _POW10[12]:
            exp10 += 1
        elif d < _POW10[11]:
            exp10 -= 1
        else:
            found = True
            break
    if not found:
        return -1
    if negative:
        out[pos] = 45
        pos += 1
    n = 12
    hundred = np.uint64(100)
    ten = np.uint64(10)
    while d % hundred == 0:
        d = d // hundred
        n -= 2
    if d % ten == 0:
        d = d // ten
        n -= 1
    if -4 <= exp10 < 12:
        if exp10 < 0:  # 0.000ddd
            out[pos] = 48
            out[pos + 1] = 46
            pos += 2
            for _ in range(-exp10 - 1):
                out[pos] = 48
                pos += 1
            return _put_digits(d, n, out, pos)
        whole = exp10 + 1
        if n <= whole:  # ddd000
            pos = _put_digits(d, n, out, pos)
            for _ in range(whole - n):
                out[pos] = 48
                pos += 1
            return pos
        p10 = _POW10[n - whole]
        q = d // p10
        pos = _put_digits(q, whole, out, pos)
        out[pos] = 46
        return _put_digits(d - q * p10, n - whole, out, pos + 1)
    p10 = _POW10[n - 1]  # d.ddde+XX
    q = d // p10
    pos = _put_digits(q, 1, out, pos)
    if n > 1:
        out[pos] = 46
        pos = _put_digits(d - q * p10, n - 1, out, pos + 1)
    out[pos] = 101  # 'e'
    out[pos + 1] = 45 if exp10 < 0 else 43
    pos += 2
    a = np.uint64(abs(exp10))
    return _put_digits(a, max(2, _n_digits(a)), out, pos)


@njit(cache=True)
def encode_rows(floats, fbits, ints, lit, lit_off, spec, src, out, offsets, bad):  # type: ignore[no-untyped-def]
    """Row ``i`` of the batch (column ``i`` of ``floats``, float64, whose IEEE bits are
    ``fbits``, its uint64 view, and of ``ints``, int64) as ``out[offsets[i]:offsets[i + 1]]``:
    for each field ``k``, the literal ``lit[lit_off[k]:lit_off[k + 1]]`` then the value of row
    ``src[k]`` converted by ``spec[k]``; then the last literal. A row with a value out of range
    is left empty and ``bad[i]`` set; returns the number of such rows. ``out`` holds
    ``len(lit) + FIELD_MAX * len(spec)`` bytes a row."""
    n = offsets.shape[0] - 1
    nf = spec.shape[0]
    pos = 0
    nbad = 0
    offsets[0] = 0
    for i in range(n):
        start = pos
        ok = True
        for k in range(nf):
            a = lit_off[k]
            size = lit_off[k + 1] - a
            for b in range(size):  # (unsigned indices: no check for a negative one)
                out[np.uint64(pos + b)] = lit[np.uint64(a + b)]
            pos += size
            kind = spec[k]
            r = src[k]
            if kind == SPEC_TIME:
                pos = put_fixed9(fbits[r, i], out, pos)
            elif kind == SPEC_FLOAT:
                pos = put_g12(floats[r, i], fbits[r, i], out, pos)
            elif kind == SPEC_INT:
                pos = put_int(ints[r, i], out, pos)
            else:
                word = _TRUE if ints[r, i] != 0 else _FALSE
                for b in range(word.shape[0]):
                    out[np.uint64(pos + b)] = word[np.uint64(b)]
                pos += word.shape[0]
            if pos < 0:
                ok = False
                break
        if ok:
            a = lit_off[nf]
            size = lit_off[nf + 1] - a
            for b in range(size):
                out[np.uint64(pos + b)] = lit[np.uint64(a + b)]
            pos += size
        else:
            pos = start
            bad[i] = 1
            nbad += 1
        offsets[i + 1] = pos
    return nbad


@njit(cache=True)
def log_times_ns(t, offset, out):  # type: ignore[no-untyped-def]
    """``out[i] = (int(t[i] * 1e9 + 0.5) if t[i] > 0 else 0) + offset`` (the Python path's
    float arithmetic; ``0 <= t[i] < 2**32`` and ``0 <= offset < 2**62`` keep it in int64)."""
    for i in range(t.shape[0]):
        x = t[i]
        out[i] = (np.int64(x * 1e9 + 0.5) if x > 0 else 0) + offset


@njit(cache=True, inline="always")
def _put_le(v, size, out, pos):  # type: ignore[no-untyped-def]
    for b in range(size):
        out[pos + b] = np.uint8((v >> (8 * b)) & 0xFF)


@njit(cache=True)
def pack_messages(datas, offsets, log_times, channel_id, out):  # type: ignore[no-untyped-def]
    """The MCAP Message records (``<BQHIQQ``: opcode 5, length, channel, sequence 0, log time,
    publish time = log time; then the data) of ``datas[offsets[i]:offsets[i + 1]]``, one
    after another in ``out`` (``offsets[-1] + 31 * n`` bytes)."""
    pos = 0
    for i in range(log_times.shape[0]):
        a = offsets[i]
        size = offsets[i + 1] - a
        out[pos] = 5
        _put_le(np.int64(22 + size), 8, out, pos + 1)
        _put_le(np.int64(channel_id), 2, out, pos + 9)
        _put_le(np.int64(0), 4, out, pos + 11)
        _put_le(log_times[i], 8, out, pos + 15)
        _put_le(log_times[i], 8, out, pos + 23)
        pos += HEADER_SIZE
        for b in range(size):  # (unsigned indices: no check for a negative one)
            out[np.uint64(pos + b)] = datas[np.uint64(a + b)]
        pos += size
