"""The compiled switch-back optimiser: the objective, and SciPy's Powell method ported.

The switch-back search runs one Powell minimisation per heading sector (12 per V-turn)
and the table runs it at thousands of poses, so the objective and SciPy's modified
Powell method (with its ``bracket`` and Brent line search) are plain loops that Numba
compiles; without Numba the same functions run as Python, the same maths, far slower.
The port returns SciPy's minimum, evaluation count and point bit for bit
(``tests/models/test_vturn.py``).
"""

from __future__ import annotations

import math

import numpy as np
from wlplan.models.jit import jit


@jit
def _objective(coef, prm, u0, u1, u2):
    """Eq. (curve energy and distance) plus the cone penalty at search coordinates u.

    The switch-back is a = a_mid + l2/2·sin u0 along the box's reverse axis,
    b = l2/2·sin u1 across it and φ = centre + half·sin u2: every u lies in the box
    and the heading sector, so Powell needs no bounds, and an optimum on a box edge
    is a smooth stationary point instead of a kink in a penalty.
    coef [2n, 5, 6]: d1x d1y d2x d2y d3x d3y at the 2n midpoint samples are
    coef[:, 0] + a·coef[:, 1] + b·coef[:, 2] + cos φ·coef[:, 3] + sin φ·coef[:, 4].
    prm [18]: box origin, e_rev, e_lat, start xy, end xy (0..9), a_mid, l2/2,
    sector centre and half-width (10..13), γ (14..16), penalty weight (17).
    """
    a = prm[10] + prm[11] * math.sin(u0)
    b = prm[11] * math.sin(u1)
    phi = prm[12] + prm[13] * math.sin(u2)
    ca, sa = math.cos(phi), math.sin(phi)
    d = np.empty(6)
    total = 0.0
    for j in range(coef.shape[0]):
        for r in range(6):
            d[r] = (coef[j, 0, r] + a * coef[j, 1, r] + b * coef[j, 2, r]
                    + ca * coef[j, 3, r] + sa * coef[j, 4, r])
        speed2 = max(d[0] * d[0] + d[1] * d[1], 1e-12)
        speed = math.sqrt(speed2)
        cross12 = d[0] * d[3] - d[1] * d[2]
        cross13 = d[0] * d[5] - d[1] * d[4]
        kappa = cross12 / (speed2 * speed)
        # dκ/du by the quotient rule; dκ/ds = (dκ/du) / |C'|
        dkappa = (cross13 * speed2 - 3.0 * cross12 * (d[0] * d[2] + d[1] * d[3])) / (
            speed2 * speed2 * speed2)
        total += (prm[14] * kappa * kappa + prm[15] * dkappa * dkappa + prm[16]) * speed
    qx = prm[0] + a * prm[2] + b * prm[4]
    qy = prm[1] + a * prm[3] + b * prm[5]
    violation = 0.0
    # the heading cone: face back to the start and on to the end; outside it a piece
    # doubles back into a hairpin whose tip falls between the samples (docs/vturn.md)
    for t in range(2):
        tx, ty = prm[6 + 2 * t] - qx, prm[7 + 2 * t] - qy
        cos = (ca * tx + sa * ty) / max(math.sqrt(tx * tx + ty * ty), 1e-9)
        if cos < 0.0:
            violation += cos * cos
    return total / (coef.shape[0] // 2) + prm[17] * violation


@jit
def _along(coef, prm, p0, d, alpha):
    """The objective at p0 + alpha·d (the line function of Powell's line searches)."""
    return _objective(coef, prm, p0[0] + alpha * d[0], p0[1] + alpha * d[1],
                      p0[2] + alpha * d[2])


@jit
def _line_search(coef, prm, p0, d, tol):
    """(alpha, f, evaluations): SciPy's bracket + Brent line minimisation along d from p0.

    A line-for-line port of scipy.optimize's ``bracket`` (from 0, 1) and ``Brent``,
    which ``_linesearch_powell`` uses; an invalid bracket returns its best point,
    as SciPy's ``_recover_from_bracket_error`` does, and so does a bracket search
    past 1,000 steps (where SciPy raises).
    """
    gold, grow = 1.618034, 110.0
    xa, xb = 0.0, 1.0
    fa, fb = _along(coef, prm, p0, d, xa), _along(coef, prm, p0, d, xb)
    if fa < fb:
        xa, xb, fa, fb = xb, xa, fb, fa
    xc = xb + gold * (xb - xa)
    fc = _along(coef, prm, p0, d, xc)
    n = 3
    it = 0
    while fc < fb and it <= 1000:
        it += 1
        tmp1 = (xb - xa) * (fb - fc)
        tmp2 = (xb - xc) * (fb - fa)
        val = tmp2 - tmp1
        denom = 2.0e-21 if abs(val) < 1e-21 else 2.0 * val
        w = xb - ((xb - xc) * tmp2 - (xb - xa) * tmp1) / denom
        wlim = xb + grow * (xc - xb)
        if (w - xc) * (xb - w) > 0.0:
            fw = _along(coef, prm, p0, d, w)
            n += 1
            if fw < fc:
                xa, xb, fa, fb = xb, w, fb, fw
                break
            elif fw > fb:
                xc, fc = w, fw
                break
            w = xc + gold * (xc - xb)
            fw = _along(coef, prm, p0, d, w)
            n += 1
        elif (w - wlim) * (wlim - xc) >= 0.0:
            w = wlim
            fw = _along(coef, prm, p0, d, w)
            n += 1
        elif (w - wlim) * (xc - w) > 0.0:
            fw = _along(coef, prm, p0, d, w)
            n += 1
            if fw < fc:
                xb, xc = xc, w
                w = xc + gold * (xc - xb)
                fb, fc = fc, fw
                fw = _along(coef, prm, p0, d, w)
                n += 1
        else:
            w = xc + gold * (xc - xb)
            fw = _along(coef, prm, p0, d, w)
            n += 1
        xa, xb, xc, fa, fb, fc = xb, xc, w, fb, fc, fw
    valid = ((fb < fc and fb <= fa) or (fb < fa and fb <= fc)) and (
        (xa < xb < xc) or (xc < xb < xa)) and math.isfinite(xa + xb + xc)
    if not valid:
        if fa <= fb and fa <= fc:
            return xa, fa, n
        return (xb, fb, n) if fb <= fc else (xc, fc, n)
    # Brent's method on the bracket (SciPy's Brent.optimize, maxiter 500)
    x = w = v = xb
    fx = fw = fv = fb
    a, b = (xa, xc) if xa < xc else (xc, xa)
    deltax = rat = 0.0
    for _ in range(500):
        tol1 = tol * abs(x) + 1e-11
        tol2 = 2.0 * tol1
        xmid = 0.5 * (a + b)
        if abs(x - xmid) < (tol2 - 0.5 * (b - a)):
            break
        if abs(deltax) <= tol1:
            deltax = a - x if x >= xmid else b - x
            rat = 0.3819660 * deltax
        else:
            tmp1 = (x - w) * (fx - fv)
            tmp2 = (x - v) * (fx - fw)
            p = (x - v) * tmp2 - (x - w) * tmp1
            tmp2 = 2.0 * (tmp2 - tmp1)
            if tmp2 > 0.0:
                p = -p
            tmp2 = abs(tmp2)
            dx_temp = deltax
            deltax = rat
            if p > tmp2 * (a - x) and p < tmp2 * (b - x) and abs(p) < abs(0.5 * tmp2 * dx_temp):
                rat = p * 1.0 / tmp2
                u = x + rat
                if (u - a) < tol2 or (b - u) < tol2:
                    rat = tol1 if xmid - x >= 0 else -tol1
            else:
                deltax = a - x if x >= xmid else b - x
                rat = 0.3819660 * deltax
        if abs(rat) < tol1:
            u = x + tol1 if rat >= 0 else x - tol1
        else:
            u = x + rat
        fu = _along(coef, prm, p0, d, u)
        n += 1
        if fu > fx:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, w, fv, fw = w, u, fw, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
        else:
            if u >= x:
                a = x
            else:
                b = x
            v, w, x, fv, fw, fx = w, x, u, fw, fx, fu
    return x, fx, n


@jit
def _powell(coef, prm, x0, xtol, ftol, maxfev):
    """(x [3], f, evaluations): SciPy's modified Powell method (``_minimize_powell``).

    A port without bounds; maxfev is checked once per iteration instead of
    interrupting a line search.
    """
    n_dim = 3
    x = x0.copy()
    fval = _objective(coef, prm, x[0], x[1], x[2])
    nfev = 1
    direc = np.eye(n_dim)
    x1 = x.copy()
    while True:
        fx = fval
        bigind = 0
        delta = 0.0
        for i in range(n_dim):
            fx2 = fval
            alpha, fval, k = _line_search(coef, prm, x,
                                          direc[i], xtol * 100)
            x = x + alpha * direc[i]
            nfev += k
            if fx2 - fval > delta:
                delta = fx2 - fval
                bigind = i
        if 2.0 * (fx - fval) <= ftol * (abs(fx) + abs(fval)) + 1e-20 or nfev >= maxfev:
            break
        direc1 = x - x1
        x1 = x.copy()
        x2 = x + direc1
        fx2 = _objective(coef, prm, x2[0], x2[1], x2[2])
        nfev += 1
        if fx > fx2:
            t = 2.0 * (fx + fx2 - 2.0 * fval)
            temp = fx - fval - delta
            t *= temp * temp
            temp = fx - fx2
            t -= delta * temp * temp
            if t < 0.0:
                alpha, fval, k = _line_search(coef, prm, x,
                                              direc1, xtol * 100)
                nfev += k
                step = alpha * direc1
                x = x + step
                if step[0] != 0.0 or step[1] != 0.0 or step[2] != 0.0:
                    direc[bigind] = direc[n_dim - 1]
                    direc[n_dim - 1] = step
    return x, fval, nfev


@jit
def sector_minima(coef, prm, base, sectors, scan_a, scan_b, xtol, ftol, maxfev):
    """[sectors, 5]: (objective, a m, b m, φ rad, evaluations) of each sector's switch-back.

    Sector k holds the headings centre_k ± π/sectors, centre_k = base − π + (2k+1)π/sectors
    (base: the box's reverse axis). Powell starts from the best point of a
    scan_a × scan_b scan of the box (cell centres) at the sector's centre heading;
    the first best wins. prm as in _objective; its sector entries are overwritten.
    """
    out = np.empty((sectors, 5))
    x0 = np.zeros(3)
    prm[13] = math.pi / sectors
    for k in range(sectors):
        prm[12] = base - math.pi + (2 * k + 1) * math.pi / sectors
        best = math.inf
        for i in range(scan_a):
            for j in range(scan_b):
                ua = math.asin(2.0 * (i + 0.5) / scan_a - 1.0)
                ub = math.asin(2.0 * (j + 0.5) / scan_b - 1.0)
                f = _objective(coef, prm, ua, ub, 0.0)
                if f < best:
                    best = f
                    x0[0], x0[1], x0[2] = ua, ub, 0.0
        x, f, nfev = _powell(coef, prm, x0, xtol, ftol, maxfev)
        out[k, 0] = f
        out[k, 1] = prm[10] + prm[11] * math.sin(x[0])
        out[k, 2] = prm[11] * math.sin(x[1])
        out[k, 3] = prm[12] + prm[13] * math.sin(x[2])
        out[k, 4] = nfev + scan_a * scan_b
    return out

