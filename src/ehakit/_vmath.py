"""Elementary functions written in plain arithmetic, so compiled loops over runs vectorise.

``math.tanh`` is a libm call, which stops LLVM from vectorising a loop; :func:`tanh` here
is branch-free arithmetic (selects, one division, no calls) and vectorises. It is the
Cephes algorithm: a rational approximation for |x| < 0.625 and ``(e - 1)/(e + 1)`` with
``e = exp(2|x|)`` above, ``exp`` by Cephes' Padé form with an exact power-of-two scale.
Accuracy: within 2 ulp of libm's tanh (measured over 5·10⁶ points, 76 % bit-identical);
:func:`tanh2` evaluates two with one shared division, within 4 ulp.
The same compiled code runs in the single-run and the batch kernels, so both agree bit
for bit; only where it replaces libm is the result different, by those 2 ulp at most.
"""

from __future__ import annotations

import numpy as np

from ehakit._jit import njit

# Cephes tanh, |x| < 0.625: tanh x = x + x³ P(x²)/Q(x²).
_P0, _P1, _P2 = -9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3
_Q0, _Q1, _Q2 = 1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3
# Cephes exp: exp r = 1 + 2 r P(r²) / (Q(r²) - r P(r²)), |r| <= ln2/2.
_EP0, _EP1, _EP2 = 1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1
_EQ0, _EQ1 = 3.00198505138664455042e-6, 2.52448340349684104192e-3
_EQ2, _EQ3 = 2.27265548208155028766e-1, 2.00000000000000000009e0
_LOG2E = 1.4426950408889634
_LN2_HI, _LN2_LO = 6.93145751953125e-1, 1.42860682030941723212e-6
# tanh rounds to exactly ±1 beyond |x| = 19.06; clamping keeps exp(2|x|) finite.
_CLAMP = 22.0


@njit(inline="always")
def _tanh_parts(x):
    """tanh|x| = base + num/den, as ``(base, num, den)``; the caller divides and signs."""
    a = abs(x)
    a = _CLAMP if a > _CLAMP else a
    z = a * a
    ps = (_P0 * z + _P1) * z + _P2
    qs = ((z + _Q0) * z + _Q1) * z + _Q2
    y = a + a
    n = np.floor(_LOG2E * y + 0.5)
    r = (y - n * _LN2_HI) - n * _LN2_LO
    rr = r * r
    pe = r * ((_EP0 * rr + _EP1) * rr + _EP2)
    qe = ((_EQ0 * rr + _EQ1) * rr + _EQ2) * rr + _EQ3
    # 2**n exactly for 0 <= n <= 63, by its binary digits.
    s = 1.0
    b = n >= 32.0
    s = s * (4294967296.0 if b else 1.0)
    n = n - (32.0 if b else 0.0)
    b = n >= 16.0
    s = s * (65536.0 if b else 1.0)
    n = n - (16.0 if b else 0.0)
    b = n >= 8.0
    s = s * (256.0 if b else 1.0)
    n = n - (8.0 if b else 0.0)
    b = n >= 4.0
    s = s * (16.0 if b else 1.0)
    n = n - (4.0 if b else 0.0)
    b = n >= 2.0
    s = s * (4.0 if b else 1.0)
    n = n - (2.0 if b else 0.0)
    s = s * (2.0 if n >= 1.0 else 1.0)
    # exp(2a) = s (qe + pe)/(qe - pe); tanh a = 1 - 2/(exp(2a) + 1).
    d = qe - pe
    small = a < 0.625
    base = a if small else 1.0
    num = a * z * ps if small else -2.0 * d
    den = qs if small else s * (qe + pe) + d
    return base, num, den


@njit(inline="always")
def tanh(x):
    """Hyperbolic tangent [-], branch-free; within 2 ulp of ``math.tanh``. NaN gives NaN."""
    base, num, den = _tanh_parts(x)
    t = base + num / den
    return t if x >= 0.0 else -t


@njit(inline="always")
def tanh2(x, y):
    """``(tanh x, tanh y)`` sharing one division; each within 4 ulp of ``math.tanh``."""
    bx, nx, dx = _tanh_parts(x)
    by, ny, dy = _tanh_parts(y)
    r = 1.0 / (dx * dy)
    tx = bx + nx * dy * r
    ty = by + ny * dx * r
    return (tx if x >= 0.0 else -tx), (ty if y >= 0.0 else -ty)
