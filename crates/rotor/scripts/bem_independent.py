"""Independent propeller BEM (Ning 2014 style residual in phi), written from the
equations, propeller convention.

Velocities at the disk: U_a = V (1 + a), U_t = Omega r (1 - a'),
tan(phi) = U_a / U_t, alpha = beta - phi.
Blade element (B blades):  dT = B q c Cn dr,  dQ = B q c Ct r dr,
   q = 0.5 rho W^2,  Cn = cl cos phi - cd sin phi,  Ct = cl sin phi + cd cos phi.
Momentum with Prandtl F on the annulus:
   dT = 4 pi r rho U_a (V a) F dr,  dQ = 4 pi r^3 rho U_a Omega a' F dr.
Equating (sigma' = B c / (2 pi r)):
   a / (1 + a) = k,  k = sigma' Cn / (4 F sin^2 phi)   ->  1/(1+a) = 1 - k
   a' / (1 - a') = k', k' = sigma' Ct / (4 F sin phi cos phi) -> 1/(1-a') = 1 + k'
Residual: R(phi) = sin(phi)/(1+a) - (V/(Omega r)) cos(phi)/(1-a')
Hover (V = 0, U_a = v): sigma' Cn / (4 F sin^2 phi) = 1 -> R = sin^2 phi - sigma' Cn/(4F).
Windmill / brake (thrust < 0): turbine induction a_t = -a; for a_t > 0.4 the
Buhl (2005) empirical curve C_T = 8/9 + (4F - 40/9) a_t + (50/9 - 4F) a_t^2
with the blade-element C_T = 4 F k_t (1 - a_t)^2, k_t = -k  (option buhl_F).
"""
import math
import numpy as np
from scipy.optimize import brentq

CD_MAX = 1.2
RHO = 1.225
MU = 1.81e-5


# ---------------------------------------------------------------- airfoils
def viterna(a, a_s, cl_s, cd_s):
    """Viterna-Corrigan: cl = A1 sin 2a + A2 cos^2 a / sin a, cd = B1 sin^2 a + B2 cos a,
    B1 = cd_max, A1 = B1/2, A2, B2 matched at the stall point a_s (radians)."""
    A1 = CD_MAX / 2
    A2 = (cl_s - CD_MAX * math.sin(a_s) * math.cos(a_s)) * math.sin(a_s) / math.cos(a_s) ** 2
    B2 = (cd_s - CD_MAX * math.sin(a_s) ** 2) / math.cos(a_s)
    cl = A1 * math.sin(2 * a) + A2 * math.cos(a) ** 2 / math.sin(a)
    cd = CD_MAX * math.sin(a) ** 2 + B2 * math.cos(a)
    return cl, cd


def flat_plate(a, cd_min):
    return 0.7 * CD_MAX * math.sin(a) * math.cos(a), CD_MAX * math.sin(a) ** 2 + cd_min * abs(math.cos(a))


class Polar1:
    """One polar (alpha deg, cl, cd), linear in alpha inside the data, Viterna to
    +-90 deg, flat plate beyond."""

    def __init__(self, alpha, cl, cd, re=None):
        self.al = np.asarray(alpha, float)
        self.cl = np.asarray(cl, float)
        self.cd = np.asarray(cd, float)
        self.re = re
        self.cd_min = float(self.cd.min())

    def eval(self, a_deg):
        a_deg = (a_deg + 180.0) % 360.0 - 180.0
        lo, hi = self.al[0], self.al[-1]
        if lo <= a_deg <= hi:
            return float(np.interp(a_deg, self.al, self.cl)), float(np.interp(a_deg, self.al, self.cd))
        a = math.radians(a_deg)
        if a_deg > hi:
            if a_deg <= 90:
                return viterna(a, math.radians(hi), self.cl[-1], self.cd[-1])
            return flat_plate(a, self.cd_min)
        if a_deg >= -90:
            return viterna(a, math.radians(lo), self.cl[0], self.cd[0])
        return flat_plate(a, self.cd_min)


def analytic_polar(alpha0=-4.0, slope=2 * math.pi, clmax=1.2, clmin=-0.5, cd0=0.02, k=0.02, clcd0=0.4,
                   n=2001):
    lo = alpha0 + math.degrees(clmin / slope)
    hi = alpha0 + math.degrees(clmax / slope)
    al = np.linspace(lo, hi, n)
    cl = slope * np.radians(al - alpha0)
    cd = cd0 + k * (cl - clcd0) ** 2
    return Polar1(al, cl, cd)


class Gridded:
    """Optional: the same model tabulated on a 0.25 deg grid and interpolated
    linearly (to quantify the effect of tabulation)."""

    def __init__(self, p):
        self.g = np.arange(-180, 180.0001, 0.25)
        v = np.array([p.eval(x) for x in self.g])
        self.cl, self.cd = v[:, 0], v[:, 1]

    def eval(self, a_deg):
        a_deg = (a_deg + 180.0) % 360.0 - 180.0
        return float(np.interp(a_deg, self.g, self.cl)), float(np.interp(a_deg, self.g, self.cd))


class MultiRe:
    """Polars at several Re, interpolated linearly in ln Re, nearest outside."""

    def __init__(self, polars):
        self.p = sorted(polars, key=lambda p: p.re)
        self.lr = [math.log(p.re) for p in self.p]

    def eval_re(self, a_deg, re):
        x = math.log(max(re, 1.0))
        if x <= self.lr[0]:
            return self.p[0].eval(a_deg)
        if x >= self.lr[-1]:
            return self.p[-1].eval(a_deg)
        i = next(i for i in range(1, len(self.lr)) if self.lr[i] >= x)
        t = (x - self.lr[i - 1]) / (self.lr[i] - self.lr[i - 1])
        l0, d0 = self.p[i - 1].eval(a_deg)
        l1, d1 = self.p[i].eval(a_deg)
        return l0 + t * (l1 - l0), d0 + t * (d1 - d0)


def read_xfoil(path):
    re = None
    rows = []
    for line in open(path):
        if 'Re =' in line:
            s = line.split('Re =')[1].split()
            re = float(s[0]) * 10 ** int(s[2])
        t = line.split()
        try:
            v = [float(x) for x in t]
        except ValueError:
            continue
        if len(v) >= 3:
            rows.append(v[:3])
    rows = np.array(rows)
    return Polar1(rows[:, 0], rows[:, 1], rows[:, 2], re)


# ---------------------------------------------------------------- geometry
def load_geom(path):
    d = np.loadtxt(path, skiprows=1)
    return d[:, 0], d[:, 1], d[:, 2]


def elements(path, R, n=40):
    rR, cR, beta = load_geom(path)
    rh, rl = rR[0] * R, rR[-1] * R
    edges = rh + (rl - rh) * np.sin(0.5 * np.pi * np.arange(n + 1) / n)
    r = 0.5 * (edges[1:] + edges[:-1])
    dr = np.diff(edges)
    c = np.interp(r / R, rR, cR) * R
    b = np.radians(np.interp(r / R, rR, beta))
    return r, dr, c, b, rh


# ---------------------------------------------------------------- solver
class BEM:
    def __init__(self, path, R, B, airfoil, n=40, buhl_F=True, use_re=False):
        self.r, self.dr, self.c, self.beta, self.rh = elements(path, R, n)
        self.R, self.B = R, B
        self.af = airfoil
        self.buhl_F = buhl_F
        self.use_re = use_re

    def F(self, r, sphi):
        s = abs(sphi)
        ft = 2 / math.pi * math.acos(math.exp(-self.B / 2 * (self.R - r) / (r * s)))
        fh = 2 / math.pi * math.acos(math.exp(-self.B / 2 * (r - self.rh) / (self.rh * s)))
        return ft * fh

    def coeffs(self, i, phi, V, Om):
        r, c, beta = self.r[i], self.c[i], self.beta[i]
        alpha = beta - phi
        if self.use_re:
            re = RHO * math.hypot(V, Om * r) * c / MU
            cl, cd = self.af.eval_re(math.degrees(alpha), re)
        else:
            cl, cd = self.af.eval(math.degrees(alpha))
        sp, cp = math.sin(phi), math.cos(phi)
        return alpha, cl, cd, cl * cp - cd * sp, cl * sp + cd * cp

    def state(self, i, phi, V, Om):
        """Returns residual and the local quantities."""
        r, c = self.r[i], self.c[i]
        sig = self.B * c / (2 * math.pi * r)
        alpha, cl, cd, Cn, Ct = self.coeffs(i, phi, V, Om)
        sp, cp = math.sin(phi), math.cos(phi)
        F = self.F(r, sp)
        kp = sig * Ct / (4 * F * sp * cp)
        ap = kp / (1 + kp)
        out = dict(alpha=alpha, cl=cl, cd=cd, Cn=Cn, Ct=Ct, F=F, ap=ap, regime='momentum', ok=True)
        if V == 0.0:
            Res = sp * sp - sig * Cn / (4 * F)
            Ut = Om * r * (1 - ap)
            out.update(Ua=Ut * sp / cp, a=float('nan'))
        else:
            k = sig * Cn / (4 * F * sp * sp)
            at_mom = -k / (1 - k) if k != 1 else float('inf')  # turbine-sense induction
            if k < 0 and at_mom > 0.4:
                # Buhl empirical region: 4 F k_t (1-a)^2 = CT_buhl(a)
                kt = -k
                Fb = F if self.buhl_F else 1.0
                # (4F kt)(1 - 2a + a^2) = 8/9 + (4Fb - 40/9) a + (50/9 - 4Fb) a^2
                # with the F-free variant the left side is 4 kt (1-a)^2 (F cancels)
                L = 4 * F * kt if self.buhl_F else 4 * kt
                A = L - (50 / 9 - 4 * Fb)
                Bq = -2 * L - (4 * Fb - 40 / 9)
                C = L - 8 / 9
                roots = np.roots([A, Bq, C]) if abs(A) > 1e-12 else np.array([-C / Bq])
                roots = [x.real for x in roots if abs(x.imag) < 1e-12 and 0.4 - 1e-9 <= x.real <= 1.0 + 1e-9]
                if not roots:
                    out['ok'] = False
                    at = at_mom
                else:
                    at = min(roots)
                a = -at
                out['regime'] = 'buhl'
            else:
                a = k / (1 - k) if k != 1 else float('inf')
                if not (1 - k > 0):
                    out['ok'] = False
            Res = sp / (1 + a) - V / (Om * r) * cp / (1 - ap)
            out.update(Ua=V * (1 + a), a=a)
        out['Ut'] = Om * r * (1 - ap)
        out['W'] = out['Ut'] / cp
        return Res, out

    def solve_el(self, i, V, Om, npts=2000):
        f = lambda p: self.state(i, p, V, Om)[0]
        eps = 1e-8
        roots = []
        for lo, hi in [(eps, math.pi / 2), (-math.pi / 2, -eps)]:
            ph = np.linspace(lo, hi, npts)
            vals = np.array([f(p) for p in ph])
            for j in range(npts - 1):
                if np.isfinite(vals[j]) and np.isfinite(vals[j + 1]) and vals[j] * vals[j + 1] <= 0:
                    p0 = brentq(f, ph[j], ph[j + 1], xtol=1e-14, rtol=1e-14)
                    Rv, st = self.state(i, p0, V, Om)
                    if st['ok'] and abs(Rv) < 1e-8:
                        roots.append((p0, st))
            if roots:
                break
        return roots

    def solve(self, V, rpm, verbose=False):
        Om = rpm * 2 * math.pi / 60
        T = Q = 0.0
        els = []
        for i in range(len(self.r)):
            roots = self.solve_el(i, V, Om)
            if not roots:
                raise RuntimeError(f'no root at element {i}')
            # physical root: the one with the largest phi (continuing from pi/2 side)
            roots.sort(key=lambda x: -x[0])
            phi, st = roots[0]
            q = 0.5 * RHO * st['W'] ** 2 * self.c[i]
            np_ = self.B * q * st['Cn']
            tp_ = self.B * q * st['Ct'] * self.r[i]
            T += np_ * self.dr[i]
            Q += tp_ * self.dr[i]
            els.append(dict(r=self.r[i], phi=math.degrees(phi), alpha=math.degrees(st['alpha']),
                            cl=st['cl'], cd=st['cd'], F=st['F'], a=st['a'], ap=st['ap'],
                            vi=st['Ua'] - V, vs=Om * self.r[i] * st['ap'], W=st['W'],
                            Tp=np_, Qp=tp_, regime=st['regime'], nroots=len(roots),
                            roots=[math.degrees(x[0]) for x in roots]))
        return T, Q, els


# ---------------------------------------------------------------- reference file
def main():
    """Writes crates/rotor/tests/data/independent_bem.json (read by tests/independent.rs).

        python3 -m venv target/venv-bem && target/venv-bem/bin/pip install numpy scipy
        target/venv-bem/bin/python crates/rotor/scripts/bem_independent.py
    """
    import glob
    import json
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[3]
    data = root.parent / "shared/data"
    if not data.is_dir():
        data = root / "tests/data"  # the repo's copy, in a fresh clone
    geom = str(next((data / "props").glob("apcsf_10x4.7__uiuc-geometry__*")))
    e63 = sorted(glob.glob(str(data / "airfoils/e63__xfoil-polar-Ncrit9__*")))
    # flyby multiplies Buhl's F = 1 curve by F (ARCHITECTURE.md); the same convention here.
    models = {
        "analytic": BEM(geom, 0.127, 2, analytic_polar(), buhl_F=False),
        "e63": BEM(geom, 0.127, 2, MultiRe([read_xfoil(f) for f in e63]), buhl_F=False, use_re=True),
    }
    cases = [(0, 3000), (0, 5000), (0, 7000), (2, 5000), (5, 5000), (10, 5000), (15, 5000), (25, 3000)]
    out = {
        "about": "independent Python BEM (crates/rotor/scripts/bem_independent.py): APC 10x4.7 SF, "
        "40 sine-spaced elements, rho 1.225, no Mach or low-Re corrections, outermost root",
        "cases": [],
    }
    for name, m in models.items():
        for v, rpm in cases:
            t, q, _ = m.solve(v, rpm)
            out["cases"].append({"airfoil": name, "v": v, "rpm": rpm, "thrust_n": t, "torque_nm": q})
            print(name, v, rpm, t, q)
    path = root / "crates/rotor/tests/data/independent_bem.json"
    path.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
