"""The compiled engine's numba kernel: blocks of simulations advanced step by step.

`osc_env.chain.compiled` packs a batch into the arrays below and calls
`block_kernel(n)` on ranges of simulations (one range per thread; the kernel
releases the GIL). A range is cut into blocks of `clock[4]` simulations, a
few tens, whose state stays in the L1 cache; every simulation of a block
takes its step before the block takes the next one. Consecutive simulations
are independent, so the processor overlaps one's step with the next one's,
where one simulation alone is a chain of dependent sines, products and
divisions that leaves most of the core idle. The generated kernel steps two
standing simulations in one body (`_paired`), the two chains side by side.

For n <= `UNROLLED` joints the kernel is generated for that n
(`_unrolled_source`): every per-joint quantity a scalar local, every sum
written out, the sines and cosines of the differences of absolute angles
taken by the identities from one sine and cosine per angle and shared by the
compensation and the plant when the readings are the state; the meter
(`_meter`) written out to read only the fields it needs and store only those
that change, and the two solves of a damped step written out. Small arrays
cost a factor of 2 here: numba cannot keep them in registers, and a store to
one may alias every other. Above `UNROLLED`, `_generic_block` runs the same
operations in loops. The helpers the kernels share take and return scalars
only: an array handed to a helper costs reference counting on every call.

The arrays, N simulations of n joints:

- `xs` (N, n, N_FIELDS) float, one joint's state contiguous: the true angle
  and rate, their readings, the amplitude, and per reading g (0 angle, 1
  rate) the meter of `measure._Crossings` at `METER + 6 g` (confirmed side,
  last raw crossing, last event, the chunk's last crossing, event count,
  whether the chunk saw a crossing);
- `fall` (N,) int: the step it fell at, 0 while it stands; `why` (N,) int
  the reason's code in `FALL_REASONS` (0 while it stands);
- `ps` (N, n + 1, n) float: the compensation's coefficients, row 0
  g f_g phi and rows 1.. f_c H (`dynamics.scaled_terms`);
- `mc` (n + 2, n) float: the plant, row 0 g phi, row 1 J, rows 2.. H;
- `bands` (N, 2) float and `strict` (N, 2) bool: each reading's crossing band
  and whether it counts every sign change (`Meter`'s strict path);
- `clock` int [first step, rows, steps, chunk, block] and `opts` float
  [timestep, damping, torque limit, fall window, angle, rate and torque noise];
- `pending` (N, delay, n) the delayed torques; `zs` (N, rows, 2, n) and `zt`
  (N, rows, n) this call's noise, rows 0 when off; `traj` (N, steps + 1, 2, n)
  the recorded readings, N 0 when off.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from functools import cache

import numba
import numpy as np

from osc_env.chain.batch import NONFINITE, WINDOW  # the fall reasons' codes (`batch.FALL_REASONS`)

MAX_VAL = 1e10  # MuJoCo's mjMAXVAL: beyond it (or NaN) a value is "bad" and MuJoCo warns
UNROLLED = 6  # joints up to which the kernel is generated per n

# Fields of `xs`, per joint: true state, readings, amplitude, then the meter of each reading.
Q, V, QR, VR, AMP = 0, 1, 2, 3, 4
METER = 5  # + 6 g: SIDE, RAW, EVENT, CHUNK_T, COUNT, SEEN
SIDE, RAW, EVENT, CHUNK_T, COUNT, SEEN = range(6)
N_FIELDS = METER + 12

#: How everything here is compiled: cached on disk, releasing the GIL, and with numpy's error model
#: (a division by zero gives inf, as in MuJoCo's C, instead of raising).
jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@jit
def _ok(x: float) -> bool:
    """Finite and within MuJoCo's mjMAXVAL."""
    return abs(x) <= MAX_VAL


@jit
def _clip(x: float, limit: float) -> float:
    return -limit if x < -limit else (limit if x > limit else x)  # mju_clip; NaN passes


@jit
def _meter(prev, y, tp, h, band, strict, side, raw, event, chunk_t, count, seen):  # type: ignore[no-untyped-def]
    """A reading goes from `prev` to `y` over the step after time tp: `measure._Crossings.update`.

    Returns the meter's new (side, raw, event, chunk_t, count, seen).
    """
    crossed = (prev > 0.0 and y < 0.0) or (prev < 0.0 and y > 0.0)  # the signs: a product of tiny samples underflows
    if strict:  # every sign change counts; the chunk's last one joins the events at the flush
        if crossed:
            return side, raw, event, tp + h * (prev / (prev - y)), count + 1.0, 1.0
        return side, raw, event, chunk_t, count, seen
    # The Schmitt trigger: an event when the signal leaves the band on the other side.
    if crossed:
        raw = max(raw, tp + h * (prev / (prev - y)))
    if abs(y) > band:
        sign = 1.0 if y > 0.0 else -1.0
        if side != 0.0 and sign != side:
            count += 1.0
            event = max(event, raw)
        side = sign
    return side, raw, event, chunk_t, count, seen


@jit
def _flush(i, xs):  # type: ignore[no-untyped-def]  # numba kernel
    """The end of a measurement chunk (or a fall): each channel's last crossing of the chunk joins its events."""
    for a in range(xs.shape[1]):
        for m in (METER, METER + 6):
            if xs[i, a, m + SEEN] != 0.0:
                xs[i, a, m + EVENT] = max(xs[i, a, m + EVENT], xs[i, a, m + CHUNK_T])
                xs[i, a, m + SEEN] = 0.0


@jit
def _generic_block(lo, hi, clock, opts, xs, fall, why, ps, mc, bands, strict, pending, drift, zs, zt, traj):  # type: ignore[no-untyped-def]  # noqa: C901
    """Any n: the operations of the generated kernel, in loops over small arrays."""
    first, rows, steps, chunk, block = clock[0], clock[1], clock[2], clock[3], clock[4]
    h, damping, limit, window, sq, sv, tn = opts[0], opts[1], opts[2], opts[3], opts[4], opts[5], opts[6]
    n, nd = xs.shape[1], pending.shape[1]
    s, c, w, qa, tau, x = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    dg, dinv, mm, dm = np.empty(n), np.empty(n), np.empty((n, n)), np.empty((n, n))
    for blo in range(lo, hi, block):
        for j in range(rows):
            k = first + j
            tp = float(k - 1) * h
            for i in range(blo, min(hi, blo + block)):
                if fall[i] != 0:
                    continue
                ok = True
                for plant in range(2):  # the compensation from the readings, then the plant at the true state
                    if plant == 0 or zs.shape[1] > 0:  # (without sensor noise the readings are the state)
                        sq_, sv_ = (QR, VR) if plant == 0 else (Q, V)
                        t_abs, r_abs = xs[i, 0, sq_], xs[i, 0, sv_]
                        for a in range(n):
                            if a > 0:
                                t_abs, r_abs = t_abs + xs[i, a, sq_], r_abs + xs[i, a, sv_]
                            s[a], c[a], w[a] = math.sin(t_abs), math.cos(t_abs), r_abs * r_abs
                    for a in range(n):
                        acc = 0.0
                        for b in range(n):
                            if b != a:
                                acc += (mc[2 + a, b] if plant else ps[i, 1 + a, b]) * (s[a] * c[b] - c[a] * s[b]) * w[b]
                                if plant:
                                    dm[a, b] = mc[2 + a, b] * (c[a] * c[b] + s[a] * s[b])
                        dm[a, a] = mc[1, a]
                        qa[a] = acc - (mc[0, a] if plant else ps[i, 0, a]) * s[a]
                    if plant == 0:  # the torque: suffix sums, the delay, actuator noise, the clamp
                        for a in range(n - 1, -1, -1):
                            tau[a] = qa[a] if a == n - 1 else tau[a + 1] + qa[a]
                        for a in range(n):
                            if nd > 0:
                                slot = (k - 1) % nd
                                tau[a], pending[i, slot, a] = pending[i, slot, a], tau[a]
                            if zt.shape[1] > 0:
                                tau[a] = tau[a] + tn * zt[i, j, a]
                            tau[a] = _clip(tau[a], limit)
                            ok = ok and _ok(tau[a]) and _ok(xs[i, a, Q]) and _ok(xs[i, a, V])
                # M_ij = sum over a >= i, b >= j of D_ab: suffix sums down the columns, then along the rows.
                for b in range(n):
                    for a in range(n - 2, -1, -1):
                        dm[a, b] += dm[a + 1, b]
                for a in range(n):
                    for b in range(n - 2, -1, -1):
                        dm[a, b] += dm[a, b + 1]
                bias = 0.0
                for a in range(n - 1, -1, -1):
                    bias += qa[a]
                    qa[a] = (-damping * xs[i, a, V] - bias) + tau[a]  # the force f
                for rep in range(2 if damping > 0.0 else 1):  # qacc = M^-1 f, then (M + h damping I)^-1 f
                    for a in range(n):
                        x[a] = qa[a]
                        for b in range(a + 1):
                            mm[a, b] = dm[a, b] + (h * damping if rep == 1 and b == a else 0.0)
                    for col in range(n):  # LDL^T: L below the diagonal of mm, 1 / D in dinv
                        acc = mm[col, col]
                        for kk in range(col):
                            acc -= mm[col, kk] * mm[col, kk] * dg[kk]
                        dg[col], dinv[col] = acc, 1.0 / acc
                        for r in range(col + 1, n):
                            acc = mm[r, col]
                            for kk in range(col):
                                acc -= mm[r, kk] * mm[col, kk] * dg[kk]
                            mm[r, col] = acc * dinv[col]
                    for r in range(n):
                        for kk in range(r):
                            x[r] -= mm[r, kk] * x[kk]
                    for r in range(n - 1, -1, -1):
                        acc = x[r] * dinv[r]
                        for kk in range(r + 1, n):
                            acc -= mm[kk, r] * x[kk]
                        x[r] = acc
                    for a in range(n):
                        ok = ok and (rep == 1 or _ok(x[a]))
                t_abs, vsum, inside = 0.0, 0.0, True  # semi-implicit Euler, then the fall rule on the true state
                for a in range(n):
                    tau[a] = xs[i, a, V] + h * x[a]  # the new rate
                    x[a] = xs[i, a, Q] + h * tau[a]  # the new angle
                    t_abs = x[a] if a == 0 else t_abs + x[a]
                    inside = inside and abs(t_abs) <= window
                    vsum += tau[a]
                if not inside and k >= drift[i, 0]:  # past the push's own drift out of the window: take it off
                    t_abs, inside, kh = 0.0, True, float(k) * h
                    for a in range(n):
                        t_abs = x[a] if a == 0 else t_abs + x[a]
                        inside = inside and abs(t_abs - kh * drift[i, 1 + a]) <= window
                finite = ok and math.isfinite(vsum)
                if not (finite and inside):
                    fall[i] = k
                    why[i] = WINDOW if finite else NONFINITE
                    _flush(i, xs)
                    continue
                for a in range(n):  # the readings, their measurement and the record
                    yq, yv = x[a], tau[a]
                    xs[i, a, Q], xs[i, a, V] = yq, yv
                    if zs.shape[1] > 0:
                        yq, yv = yq + sq * zs[i, j, 0, a], yv + sv * zs[i, j, 1, a]
                    for g in range(2):
                        y, m = (yq, METER) if g == 0 else (yv, METER + 6)
                        new = _meter(
                            xs[i, a, QR + g], y, tp, h, bands[i, g], strict[i, g], xs[i, a, m], xs[i, a, m + 1],
                            xs[i, a, m + 2], xs[i, a, m + 3], xs[i, a, m + 4], xs[i, a, m + 5],
                        )  # fmt: skip
                        (
                            xs[i, a, m],
                            xs[i, a, m + 1],
                            xs[i, a, m + 2],
                            xs[i, a, m + 3],
                            xs[i, a, m + 4],
                            xs[i, a, m + 5],
                        ) = new
                    xs[i, a, AMP] = max(xs[i, a, AMP], abs(yq))
                    xs[i, a, QR], xs[i, a, VR] = yq, yv
                    if traj.shape[0] > 0:
                        traj[i, k, 0, a], traj[i, k, 1, a] = yq, yv
            if k % chunk == 0 or k == steps:
                for i in range(blo, min(hi, blo + block)):
                    _flush(i, xs)


def _unrolled_source(n: int) -> str:  # noqa: C901
    """The source of `_block{n}`: `_generic_block`'s operations for n joints, in scalar locals."""
    J = range(n)
    pairs = [(a, b) for a in J for b in J if a < b]

    def chain(name: str, src: str) -> list[str]:  # running sums down the joints: relative to absolute
        return [f"{name}0 = {src}0", *(f"{name}{a} = {name}{a - 1} + {src}{a}" for a in J if a)]

    def trig(t: str, r: str, s: str, c: str, w: str, d: str, e: str) -> list[str]:
        out = [f"{s}{a} = math.sin({t}{a}); {c}{a} = math.cos({t}{a}); {w}{a} = {r}{a} * {r}{a}" for a in J]
        out += [f"{d}{a}_{b} = {s}{a} * {c}{b} - {c}{a} * {s}{b}" for a, b in pairs]  # sin(theta_a - theta_b)
        return out + [f"{e}{a}_{b} = {c}{a} * {c}{b} + {s}{a} * {s}{b}" for a, b in pairs]  # cos(theta_a - theta_b)

    def forces(name: str, coef: Callable[[int, int], str], grav: Callable[[int], str], s: str, d: str, w: str):  # type: ignore[no-untyped-def]
        """Q_a = sum_b coef_ab sin(theta_a - theta_b) w_b - grav_a s_a, the sums in b order (`kernel_columns`)."""
        out = []
        for a in J:
            terms = [
                ("-" if b < a else "+", f"{coef(a, b)} * {d}{min(a, b)}_{max(a, b)} * {w}{b}") for b in J if b != a
            ]
            text = "".join(f" {sign} {t}" for sign, t in terms).removeprefix(" + ").strip() or "0.0"
            out.append(f"{name}{a} = ({text}) - {grav(a)} * {s}{a}")
        return out

    def meter(a: int, g: int, prev: str, y: str) -> list[str]:
        """`_meter` written out: it reads the meter's fields it needs and stores only the ones that change."""
        side, raw, event, chunk_t, count, seen = (f"xs[i, {a}, {METER + 6 * g + f}]" for f in range(6))
        return [
            f"if ({prev} > 0.0 and {y} < 0.0) or ({prev} < 0.0 and {y} > 0.0):",
            f"    tc = tp + h * ({prev} / ({prev} - {y}))",
            f"    if strict{g}:",
            f"        {chunk_t} = tc; {count} = {count} + 1.0; {seen} = 1.0",
            "    else:",
            f"        {raw} = max({raw}, tc)",
            f"if not strict{g} and abs({y}) > band{g}:",
            f"    sign = 1.0 if {y} > 0.0 else -1.0",
            f"    side = {side}",
            "    if sign != side:",
            "        if side != 0.0:",
            f"            {count} = {count} + 1.0; {event} = max({event}, {raw})",
            f"        {side} = sign",
        ]

    def solve(dd: str) -> list[str]:
        """A = (M + dd I)^-1 F by LDL^T (dd "" for M itself): L below the diagonal, K the pivots, I = 1 / K."""
        out = []
        for col in J:
            sub = "".join(f" - L{col}_{k} * L{col}_{k} * K{k}" for k in range(col))
            out.append(f"K{col} = (M{col}_{col}{dd}){sub}; I{col} = 1.0 / K{col}")
            for r in range(col + 1, n):
                sub = "".join(f" - L{r}_{k} * L{col}_{k} * K{k}" for k in range(col))
                out.append(f"L{r}_{col} = (M{r}_{col}{sub}) * I{col}")
        out += [f"Z{r} = F{r}" + "".join(f" - L{r}_{k} * Z{k}" for k in range(r)) for r in J]
        back = (f"A{r} = Z{r} * I{r}" + "".join(f" - L{k}_{r} * A{k}" for k in range(r + 1, n)) for r in reversed(J))
        return out + list(back)

    step = [
        *(f"y{a} = xs[i, {a}, QR]; u{a} = xs[i, {a}, VR]; q{a} = xs[i, {a}, Q]; v{a} = xs[i, {a}, V]" for a in J),
        *chain("t", "y"),
        *chain("r", "u"),
        *trig("t", "r", "s", "c", "w", "d", "e"),
        # 1. The compensation from the readings, delayed, noisy and clamped.
        *forces("T", lambda a, b: f"ps[i, {1 + a}, {b}]", lambda a: f"ps[i, 0, {a}]", "s", "d", "w"),
        *(f"T{a} = T{a + 1} + T{a}" for a in reversed(J) if a < n - 1),
        "if nd > 0:",
        "    slot = (k - 1) % nd",
        *(f"    T{a}, pending[i, slot, {a}] = pending[i, slot, {a}], T{a}" for a in J),
        "if zt.shape[1] > 0:",
        *(f"    T{a} = T{a} + tn * zt[i, j, {a}]" for a in J),
        *(f"T{a} = -limit if T{a} < -limit else (limit if T{a} > limit else T{a})" for a in J),  # mju_clip
        # (the checks joined by & rather than `and`: no branch per value)
        "ok = " + " & ".join(f"(abs(T{a}) <= MAX_VAL) & (abs(q{a}) <= MAX_VAL) & (abs(v{a}) <= MAX_VAL)" for a in J),
        # 2. The plant's bias and mass matrix at the true state (the readings' trig without sensor noise).
        "if zs.shape[1] > 0:",
        *(f"    {x}" for x in chain("t", "q") + chain("r", "v") + trig("t", "r", "S", "C", "W", "D", "E")),
        "else:",
        *(f"    S{a} = s{a}; C{a} = c{a}; W{a} = w{a}" for a in J),
        *(f"    D{a}_{b} = d{a}_{b}; E{a}_{b} = e{a}_{b}" for a, b in pairs),
        *forces("B", lambda a, b: f"H{min(a, b)}_{max(a, b)}", lambda a: f"G{a}", "S", "D", "W"),
        *(
            f"X{a}_{b} = "
            + (f"J{a}" if a == b else f"H{min(a, b)}_{max(a, b)} * E{min(a, b)}_{max(a, b)}")
            + (f" + X{a + 1}_{b}" if a < n - 1 else "")
            for a in reversed(J)
            for b in J
        ),
        *(f"M{a}_{b} = X{a}_{b}" + (f" + M{a}_{b + 1}" if b < n - 1 else "") for a in J for b in reversed(J)),
        f"P{n - 1} = 0.0 + B{n - 1}",
        *(f"P{a} = P{a + 1} + B{a}" for a in reversed(J) if a < n - 1),
        *(f"F{a} = (-damping * v{a} - P{a}) + T{a}" for a in J),
        # 3. qacc = M^-1 f (MuJoCo warns on it), then with damping the implicit (M + h damping I)^-1 f: LDL^T,
        # written out twice rather than as a loop over the two solves.
        *solve(""),
        "ok = ok & " + " & ".join(f"(abs(A{a}) <= MAX_VAL)" for a in J),
        "if damping > 0.0:",
        "    dd = h * damping",
        *(f"    {x}" for x in solve(" + dd")),
        # 4. Semi-implicit Euler, the fall rule on the true state, then the readings and their measurement.
        *(f"v{a} = v{a} + h * A{a}; q{a} = q{a} + h * v{a}" for a in J),
        *chain("t", "q"),
        f"finite = ok & math.isfinite({' + '.join(f'v{a}' for a in J)})",
        f"inside = {' and '.join(f'abs(t{a}) <= window' for a in J)}",
        "if not inside and k >= drift[i, 0]:  # past the push's own drift out of the window: take it off",
        "    kh = float(k) * h",
        f"    inside = {' and '.join(f'abs(t{a} - kh * drift[i, {1 + a}]) <= window' for a in J)}",
    ]
    commit = [  # the step stands: the new state, the readings, their measurement and the record
        *(f"xs[i, {a}, Q] = q{a}; xs[i, {a}, V] = v{a}" for a in J),
        "if zs.shape[1] > 0:",
        *(f"    q{a} = q{a} + sq * zs[i, j, 0, {a}]; v{a} = v{a} + sv * zs[i, j, 1, {a}]" for a in J),
        "band0 = bands[i, 0]; band1 = bands[i, 1]; strict0 = strict[i, 0]; strict1 = strict[i, 1]",
        *(x for a in J for x in meter(a, 0, f"y{a}", f"q{a}")),
        *(x for a in J for x in meter(a, 1, f"u{a}", f"v{a}")),
        *(
            f"xs[i, {a}, AMP] = max(xs[i, {a}, AMP], abs(q{a})); xs[i, {a}, QR] = q{a}; xs[i, {a}, VR] = v{a}"
            for a in J
        ),
        "if traj.shape[0] > 0:",
        *(f"    traj[i, k, 0, {a}] = q{a}; traj[i, k, 1, {a}] = v{a}" for a in J),
    ]
    head = [
        f"def _block{n}(lo, hi, clock, opts, xs, fall, why, ps, mc, bands, strict, pending, drift, zs, zt, traj):",
        "    first, rows, steps, chunk, block = clock[0], clock[1], clock[2], clock[3], clock[4]",
        "    h, damping, limit, window, sq, sv, tn = opts[0], opts[1], opts[2], opts[3], opts[4], opts[5], opts[6]",
        "    nd = pending.shape[1]",
        *(f"    G{a} = mc[0, {a}]; J{a} = mc[1, {a}]" for a in J),
        *(f"    H{a}_{b} = mc[{2 + a}, {b}]" for a, b in pairs),
        "    for blo in range(lo, hi, block):",
        "        end = min(hi, blo + block)",
        "        for j in range(rows):",
        "            k = first + j",
        "            tp = float(k - 1) * h",
        "            i = blo",
        "            while i < end:",
        "                if i + 1 < end and fall[i] == 0 and fall[i + 1] == 0:  # two standing simulations together",
        "                    i1 = i + 1",
        *(" " * 20 + x for x in _paired(step, commit)),
        "                    i += 2",
        "                    continue",
        "                if fall[i] == 0:",
        *(" " * 20 + x for x in step + _settle(commit, "", "i")),
        "                i += 1",
    ]
    tail = [
        "            if k % chunk == 0 or k == steps:",
        "                for i in range(blo, end):",
        "                    _flush(i, xs)",
    ]
    return "\n".join(head + tail) + "\n"


def _settle(commit: list[str], sfx: str, i: str) -> list[str]:
    """The end of one simulation's step: its fall (the step, the reason, the meter's flush), or `commit`."""
    return [
        f"if not (finite{sfx} and inside{sfx}):",
        f"    fall[{i}] = k",
        f"    why[{i}] = WINDOW if finite{sfx} else NONFINITE",
        f"    _flush({i}, xs)",
        "else:",
        *(f"    {line}" for x in commit for line in x.splitlines()),
    ]


def _paired(step: list[str], commit: list[str]) -> list[str]:
    """One step of simulations i and i1 at once: `step` for both, statement by statement, then each one's end.

    One simulation's step is a chain of dependent operations (the sines, the
    pivots' divisions) that leaves most of the core idle; with two independent
    chains side by side in one basic block the processor runs one's operations
    while the other's wait. The second copy's locals get the suffix "_" and
    its index is i1; the operations are the same, so each result is the same
    to the bit. (Four side by side spill registers and run slower; the
    compiler does not pack the pairs into vector instructions, their fields
    being a row of `xs` apart.)
    """
    tree = ast.parse("\n".join(step + commit))
    own = {node.id for node in ast.walk(tree) if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store)}

    class Second(ast.NodeTransformer):
        def visit_Name(self, node: ast.Name) -> ast.Name:  # noqa: N802 - the visitor's name
            if node.id in own:
                return ast.Name(node.id + "_", node.ctx)
            return ast.Name("i1", node.ctx) if node.id == "i" else node

    def statements(lines: list[str]) -> tuple[list[str], list[str]]:
        first = ast.parse("\n".join(lines)).body
        second = [Second().visit(ast.parse(ast.unparse(x)).body[0]) for x in first]
        return [ast.unparse(x) for x in first], [ast.unparse(x) for x in second]

    a, b = statements(step)
    out = [line for x, y in zip(a, b, strict=True) for line in (x + "\n" + y).splitlines()]
    ca, cb = statements(commit)
    return out + _settle(ca, "", "i") + _settle(cb, "_", "i1")


@cache
def block_kernel(n: int) -> Callable[..., None]:
    """The compiled kernel for n joints: generated for n <= UNROLLED, `_generic_block` above.

    The generated function is compiled as if it were written in this file, so
    numba's disk cache keeps it (keyed on its bytecode) and drops it when this
    file changes.
    """
    if n > UNROLLED:
        return _generic_block
    namespace = dict(globals())
    exec(compile(_unrolled_source(n), __file__, "exec"), namespace)  # noqa: S102 - generated from n only
    return jit(namespace[f"_block{n}"])
