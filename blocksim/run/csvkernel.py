"""The compiled kernels of :mod:`blocksim.run.csvtext` (imported only when numba is)."""

from __future__ import annotations

import functools
from fractions import Fraction
from typing import Any

import numba
import numpy as np

#: Decimal exponents k of the tables of 10^k as double-doubles (``hi + lo``).
K_MIN, K_MAX = -310, 345
#: Magnitudes below SMALL (above BIG) are scaled by 2^SHIFT (2^-SHIFT), exactly, before the
#: product, and multiplied by 10^k * 2^-SHIFT (2^SHIFT): Dekker's splitting then neither
#: overflows nor loses bits to subnormals.
SMALL, BIG, SHIFT = 1e-250, 1e250, 600
#: Distance of the scaled value's fraction from 1/2 below which Python decides the rounding.
TIE_MARGIN = 1e-9
#: Bytes a value may take (``-1.234567891e-100`` is 17), and one for the separator.
SLOT = 18


@functools.cache
def pow10_table() -> tuple[np.ndarray, np.ndarray]:
    """``10^k * 2^s`` for ``K_MIN <= k <= K_MAX`` and s = 0, -SHIFT, SHIFT (rows) as ``hi +
    lo``: hi the nearest double, lo the nearest double to the rest (exact rational
    arithmetic); 0 where the value does not fit a double (never read)."""
    hi = np.zeros((3, K_MAX - K_MIN + 1))
    lo = np.zeros_like(hi)
    for row, s in enumerate((0, -SHIFT, SHIFT)):
        for i, k in enumerate(range(K_MIN, K_MAX + 1)):
            exact = Fraction(10) ** k * Fraction(2) ** s
            if not Fraction(10) ** -290 < exact < Fraction(10) ** 290:
                continue
            h = float(exact)
            hi[row, i] = h
            lo[row, i] = float(exact - Fraction(h))
    return hi, lo


def _njit(fn: Any) -> Any:
    return numba.njit(cache=True, nogil=True)(fn)


@_njit
def scaled_digits(a: float, x0: int, hi: np.ndarray, lo: np.ndarray) -> tuple[int, int]:
    # S = a * 10^(9 - x0) (a double-double); N = S rounded to nearest, and a status:
    # 0 ok; 1 S >= 1e10 and -1 S < 1e9 (x0 is not the decimal exponent of a); 3 S rounds
    # up to 1e10 (N = 1e9, the exponent is x0 + 1); 2 too close to a tie to decide.
    k = 9 - x0
    row = 0
    if a < SMALL:
        a = a * 2.0 ** SHIFT
        row = 1
    elif a > BIG:
        a = a * 2.0 ** -SHIFT
        row = 2
    th = hi[row, k - K_MIN]
    tl = lo[row, k - K_MIN]
    ph = a * th
    # Dekker's exact product: a * th = ph + pl.
    c = 134217729.0
    t = c * a
    ah = t - (t - a)
    al = a - ah
    t = c * th
    bh = t - (t - th)
    bl = th - bh
    pl = ((ah * bh - ph) + ah * bl + al * bh) + al * bl
    f = np.floor(ph)
    r = (ph - f) + (pl + a * tl)
    if r >= 1.0:
        f += 1.0
        r -= 1.0
    elif r < 0.0:
        f -= 1.0
        r += 1.0
    if f >= 1e10:
        return 0, 1
    if f < 1e9:
        return 0, -1
    if abs(r - 0.5) < TIE_MARGIN:
        return 0, 2
    n = int(f) + (1 if r > 0.5 else 0)
    if n == 10000000000:
        return 1000000000, 3
    return n, 0

@_njit
def put_value(v: float, out: np.ndarray, pos: int, hi: np.ndarray, lo: np.ndarray,
              digits: np.ndarray) -> int:
    # Writes v at out[pos:], returns the new position, or -1 if Python must format it.
    if v == 0.0:
        if np.signbit(v):
            out[pos] = 45
            pos += 1
        out[pos] = 48
        return pos + 1
    a = abs(v)
    if not a < np.inf:  # inf, NaN
        return -1
    x = int(np.floor(np.log10(a)))
    n, status = scaled_digits(a, x, hi, lo)
    for _ in range(3):
        if status == 1:
            x += 1
        elif status == -1:
            x -= 1
        else:
            break
        n, status = scaled_digits(a, x, hi, lo)
    if status == 3:
        x += 1
    elif status != 0:
        return -1
    for i in range(9, -1, -1):
        digits[i] = 48 + n % 10
        n //= 10
    nsig = 10
    while digits[nsig - 1] == 48:
        nsig -= 1
    if v < 0.0:
        out[pos] = 45
        pos += 1
    if -4 <= x < 10:
        if x >= 0:
            for i in range(x + 1):
                out[pos] = digits[i]
                pos += 1
            if nsig > x + 1:
                out[pos] = 46
                pos += 1
                for i in range(x + 1, nsig):
                    out[pos] = digits[i]
                    pos += 1
        else:
            out[pos] = 48
            out[pos + 1] = 46
            pos += 2
            for _ in range(-x - 1):
                out[pos] = 48
                pos += 1
            for i in range(nsig):
                out[pos] = digits[i]
                pos += 1
        return pos
    out[pos] = digits[0]
    pos += 1
    if nsig > 1:
        out[pos] = 46
        pos += 1
        for i in range(1, nsig):
            out[pos] = digits[i]
            pos += 1
    out[pos] = 101
    out[pos + 1] = 45 if x < 0 else 43
    pos += 2
    e = abs(x)
    if e >= 100:
        out[pos] = 48 + e // 100
        pos += 1
    out[pos] = 48 + (e // 10) % 10
    out[pos + 1] = 48 + e % 10
    return pos + 2

@_njit
def rows_text(data: np.ndarray, hi: np.ndarray, lo: np.ndarray
              ) -> tuple[np.ndarray, int, np.ndarray, np.ndarray, int]:
    nrow, ncol = data.shape
    out = np.empty(nrow * ncol * SLOT + 1, dtype=np.uint8)
    digits = np.empty(10, dtype=np.uint8)
    skipped = np.empty(nrow, dtype=np.int64)
    at = np.empty(nrow, dtype=np.int64)
    nskip = 0
    pos = 0
    for i in range(nrow):
        start = pos
        for j in range(ncol):
            if j:
                out[pos] = 44
                pos += 1
            pos = put_value(data[i, j], out, pos, hi, lo, digits)
            if pos < 0:
                break
        if pos < 0:
            skipped[nskip] = i
            at[nskip] = start
            nskip += 1
            pos = start
            continue
        out[pos] = 10
        pos += 1
    return out, pos, skipped, at, nskip
