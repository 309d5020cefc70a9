"""Derive the H-drive equations of motion with sympy and generate :mod:`._equations`.

Run ``python -m hdrive_hil.model.derive`` (needs the ``model`` extra, i.e. sympy) to regenerate
``_equations.py`` and its C twin ``_equations.h`` (the bias forces, for the compiled fixed-step
plant ``_fastplant.c``); the runtime never imports sympy.  A test regenerates both texts and
compares them with the committed files, so they cannot drift apart.

Model (see ``docs/model.md``): six generalized coordinates, all minimal, no algebraic constraint

======  =====================================================================================
``y1``  Y1 carriage on its guide (its encoder), m
``y2``  Y2 carriage on its guide (its encoder), m
``yb``  beam reference point (midway between the two joints), Y, m
``phi`` beam yaw, rad
``ub``  beam reference point, X (compliance of the joints along the beam), m
``x``   X carriage along the beam, relative to the beam reference point (X encoder), m
======  =====================================================================================

The beam is joined to carriage ``i`` at beam-local ``(-d, 0)`` / ``(+d, 0)`` by a leaf-spring joint:
a translational spring/damper along Y, one along X and a rotational one (the carriages do not
rotate).  The X carriage rides on the beam (rigid across the beam) and yaws with it; its centre
of mass lies ``e_x`` across the beam axis, so an X acceleration yaws the beam (``m_x a_x e_x``).
Kinetic energy comes from :mod:`sympy.physics.mechanics` bodies, the joint forces from a potential
and a Rayleigh dissipation function; Lagrange's equations then give
``M(q) q'' = Q(q, q') + Q_applied``.
Motor, cogging and friction forces act on ``y1``, ``y2`` and ``x`` only and are added at runtime.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

#: Names of the mechanical parameters, in the order the generated functions take them.
MECH_PARAMS: tuple[str, ...] = (
    "m_c1", "m_c2", "m_b", "m_x", "J_b", "J_x", "d",
    "k_y1", "k_y2", "c_y1", "c_y2", "k_x1", "k_x2", "c_x1", "c_x2",
    "k_r1", "k_r2", "c_r1", "c_r2", "e_x",
)  # fmt: skip
COORDS: tuple[str, ...] = ("y1", "y2", "yb", "phi", "ub", "x")

OUTPUT = Path(__file__).with_name("_equations.py")
OUTPUT_C = Path(__file__).with_name("_equations.h")


def derive() -> dict[str, Any]:
    """Derive mass matrix, bias forces, energies and the linearization Hessians symbolically.

    Returns
    -------
    dict
        ``q``, ``qd`` (symbol tuples), ``p`` (parameter symbols), ``M`` (6x6), ``Q`` (6x1 bias
        generalized force: minus Coriolis/centrifugal, minus spring and damper forces), ``T``,
        ``V``, ``K`` (Hessian of V), ``C`` (Hessian of the dissipation function).
    """
    import sympy as sp
    from sympy.physics import mechanics as me

    t = me.dynamicsymbols._t
    qf = me.dynamicsymbols(" ".join(COORDS))
    qdf = [sp.diff(qi, t) for qi in qf]
    p = sp.symbols(" ".join(MECH_PARAMS), positive=True)
    P = dict(zip(MECH_PARAMS, p, strict=True))
    y1, y2, yb, phi, ub, x = qf

    N = me.ReferenceFrame("N")
    B = N.orientnew("B", "Axis", (phi, N.z))  # beam frame, rotates with the yaw
    origin = me.Point("O")
    origin.set_vel(N, 0)
    # carriages: translate along Y only (their X position is fixed by the guide)
    p1 = origin.locatenew("P1", -P["d"] * N.x + y1 * N.y)
    p2 = origin.locatenew("P2", P["d"] * N.x + y2 * N.y)
    pb = origin.locatenew("PB", ub * N.x + yb * N.y)  # beam reference point = beam centre of mass
    # X carriage: its centre of mass sits e_x across the beam axis (towards +Y in the beam frame)
    px = pb.locatenew("PX", x * B.x + P["e_x"] * B.y)
    for pt in (p1, p2, pb, px):
        pt.set_vel(N, pt.pos_from(origin).dt(N))
    inertia_b = me.inertia(B, 0, 0, P["J_b"])
    inertia_x = me.inertia(B, 0, 0, P["J_x"])
    bodies = [
        me.Particle("C1", p1, P["m_c1"]),
        me.Particle("C2", p2, P["m_c2"]),
        me.RigidBody("Beam", pb, B, P["m_b"], (inertia_b, pb)),
        me.RigidBody("XCar", px, B, P["m_x"], (inertia_x, px)),
    ]
    T = sp.expand(sp.trigsimp(sum(b.kinetic_energy(N) for b in bodies)))
    _check_x_thrust_pair(N, B, pb, qf, qdf, x, t)

    # joint deflections: beam joint point minus carriage attachment point
    j1 = pb.locatenew("J1", -P["d"] * B.x).pos_from(p1)
    j2 = pb.locatenew("J2", P["d"] * B.x).pos_from(p2)
    dx1, dy1 = j1.dot(N.x), j1.dot(N.y)
    dx2, dy2 = j2.dot(N.x), j2.dot(N.y)
    # leaf-spring joints: (deflection, stiffness, damping); the carriages do not rotate
    joints = [
        (dy1, P["k_y1"], P["c_y1"]), (dy2, P["k_y2"], P["c_y2"]),
        (dx1, P["k_x1"], P["c_x1"]), (dx2, P["k_x2"], P["c_x2"]),
        (phi, P["k_r1"] + P["k_r2"], P["c_r1"] + P["c_r2"]),
    ]  # fmt: skip
    V = sum(sp.Rational(1, 2) * k * e**2 for e, k, _ in joints)
    R = sum(sp.Rational(1, 2) * c * sp.diff(e, t) ** 2 for e, _, c in joints)

    # Lagrange's equations of the kinetic energy: M(q) q'' - Q_inertial(q, q') = 0
    qdd = [sp.diff(v, t) for v in qdf]
    eqs = [sp.diff(sp.diff(T, qdf[i]), t) - sp.diff(T, qf[i]) for i in range(len(qf))]
    Mm = sp.Matrix([[sp.diff(e, a) for a in qdd] for e in eqs])
    Q_inertial = [-e.subs({a: 0 for a in qdd}) for e in eqs]
    # joint forces -dV/dq - dR/dq', kept in the factored form sum_j -(k e_j + c e_j') de_j/dq
    # so that the generated code computes each deflection once
    Q_joint = [
        -sum((k * e + c * sp.diff(e, t)) * sp.diff(e, qi) for e, k, c in joints) for qi in qf
    ]

    # plain symbols in place of functions of time
    qs = sp.symbols(" ".join(COORDS))
    qds = sp.symbols(" ".join(c + "d" for c in COORDS))
    sub = {**dict(zip(qdf, qds, strict=True)), **dict(zip(qf, qs, strict=True))}

    def plain(expr: Any) -> Any:
        return sp.expand(sp.sympify(expr).subs(sub))

    Q = [
        sp.trigsimp(plain(qi)) + sp.sympify(qj).subs(sub)
        for qi, qj in zip(Q_inertial, Q_joint, strict=True)
    ]
    Vs, Rs = plain(V), plain(R)
    Ks = sp.hessian(Vs, qs)
    Cs = sp.hessian(Rs, qds)
    return {
        "q": qs, "qd": qds, "p": p, "M": Mm.applyfunc(plain),
        "Q": sp.Matrix(Q),
        "T": plain(T), "V": Vs, "K": Ks.applyfunc(sp.expand), "C": Cs.applyfunc(sp.expand),
    }  # fmt: skip


def _check_x_thrust_pair(N: Any, B: Any, pb: Any, qf: Any, qdf: Any, x: Any, t: Any) -> None:
    """Check that the X thrust line's offset across the beam drops out of the equations.

    The X motor pushes the carriage with ``F B.x`` along a line ``e_f`` across the beam axis and
    the beam with ``-F B.x`` along the same line.  Its generalized force (partial velocities of
    the carriage point minus those of the coincident beam point) must be ``F`` on ``x`` alone:
    the carriage yaws with the beam, so the guide carries the moment ``F (e_x - e_f)`` and the
    beam feels ``F e_x`` whatever ``e_f`` is (docs/model.md, section 3).
    """
    import sympy as sp

    e_f, force = sp.symbols("e_f F")
    on_car = pb.locatenew("FX", x * B.x + e_f * B.y)
    on_beam = pb.locatenew("FB", x * B.x + e_f * B.y)
    v_car = pb.vel(N) + sp.diff(x, t) * B.x + B.ang_vel_in(N).cross(on_car.pos_from(pb))
    v_beam = pb.vel(N) + B.ang_vel_in(N).cross(on_beam.pos_from(pb))
    q_thrust = [sp.simplify(force * B.x.dot(v_car.diff(qd, N) - v_beam.diff(qd, N))) for qd in qdf]
    expected = [0] * (len(qf) - 1) + [force]
    if [sp.simplify(a - b) for a, b in zip(q_thrust, expected, strict=True)] != [0] * len(qf):
        raise RuntimeError(f"derive: X thrust pair is not F on x alone: {q_thrust}")


def _cse(exprs: list[Any]) -> tuple[list[Any], list[Any]]:
    """Common subexpressions of ``exprs``: the one elimination both printers print."""
    import sympy as sp

    return sp.cse(exprs, symbols=sp.numbered_symbols("_t"), optimizations="basic")


def _emit(name: str, args: str, doc: str, exprs: list[Any], ret: str) -> str:
    """Python source of one function returning ``exprs`` (common subexpressions shared)."""
    from sympy.printing.pycode import PythonCodePrinter

    class _Printer(PythonCodePrinter):  # sin/cos from the module namespace, not math.sin
        def _print_Function(self, expr: Any) -> str:  # noqa: N802
            return f"{expr.func.__name__}({', '.join(self._print(a) for a in expr.args)})"

        _print_sin = _print_Function
        _print_cos = _print_Function

    printer = _Printer({"standard": "python3"})
    repl, red = _cse(exprs)
    lines = [f"def {name}({args}):", f'    """{doc}"""']
    for s, e in repl:
        lines.append(f"    {s} = {printer.doprint(e)}")
    vals = [printer.doprint(e) for e in red]
    if ret == "tuple":
        lines.append("    return (")
        lines.extend(f"        {v}," for v in vals)
        lines.append("    )")
    else:  # square matrix given row-major
        n = round(len(vals) ** 0.5)
        lines.append("    return [")
        for r in range(n):
            lines.append("        [" + ", ".join(vals[r * n : (r + 1) * n]) + "],")
        lines.append("    ]")
    return "\n".join(lines) + "\n"


def _emit_c(name: str, doc: str, args: list[tuple[str, list[str]]], exprs: list[Any]) -> str:
    """C99 source of ``static void name(...)`` writing ``exprs`` to ``out``.

    ``args`` are (array name, element names): each element the expressions use becomes a
    ``const double`` local.  The common subexpressions are those of :func:`_emit`, printed in
    the same order, so that the C function performs the same floating-point operations as the
    Python one.
    """
    from sympy.printing.c import C99CodePrinter

    printer = C99CodePrinter()
    repl, red = _cse(exprs)
    used = {str(v) for e in [*(e for _, e in repl), *red] for v in e.free_symbols}
    params = ", ".join([*(f"const double *{a}" for a, _ in args), "double *out"])
    lines = [f"/* {doc} */", f"static void {name}({params}) {{"]
    for arr, names in args:
        lines.extend(
            f"    const double {v} = {arr}[{i}];" for i, v in enumerate(names) if v in used
        )
    for s, e in repl:
        lines.append(f"    const double {s} = {printer.doprint(e)};")
    lines.extend(f"    out[{i}] = {printer.doprint(e)};" for i, e in enumerate(red))
    lines.append("}")
    return "\n".join(lines) + "\n"


def generate_files() -> dict[Path, str]:
    """Texts of ``_equations.py`` and of its C twin ``_equations.h`` from one derivation.

    Deterministic for a given sympy version.  The C header holds the bias forces only (the
    fixed-step plant in ``_fastplant.c`` needs nothing else); the Python module is both the
    fallback without a compiler and the reference the tests compare the C plant against.
    """
    import sympy as sp

    r = derive()
    q, qd = r["q"], r["qd"]
    pargs = ", ".join(MECH_PARAMS)
    qargs = ", ".join(str(s) for s in q)
    qdargs = ", ".join(str(s) for s in qd)
    # the fast path passes sin/cos of the yaw instead of recomputing them per function
    sphi, cphi = sp.symbols("sphi cphi")
    phi = q[3]

    def trig(e: Any) -> Any:
        rules = {sp.sin(2 * phi): 2 * sphi * cphi, sp.cos(2 * phi): cphi**2 - sphi**2}
        return sp.sympify(e).subs(rules).subs({sp.sin(phi): sphi, sp.cos(phi): cphi})

    header = (
        '"""Generated by ``python -m hdrive_hil.model.derive``: do not edit.\n\n'
        "Equations of motion of the H-drive in minimal coordinates q = (y1, y2, yb, phi, ub, x),\n"
        "``M(q) q'' = Q(q, q') + Q_applied``; see :mod:`hdrive_hil.model.derive`.\n"
        '"""\n\n'
        "# ruff: noqa\n"
        "# fmt: off\n"
        "# mypy: ignore-errors\n"
        "from math import cos, sin\n\n"
        f"SYMPY_VERSION = {sp.__version__!r}\n"
        f"MECH_PARAMS = {MECH_PARAMS!r}\n"
        f"COORDS = {COORDS!r}\n"
    )
    bias = [trig(e) for e in r["Q"]]
    funcs = [
        ("bias_forces", f"{qargs}, {qdargs}, sphi, cphi, {pargs}",
         "Q(q, q'): minus velocity-product, spring and damper generalized forces.", bias, "tuple"),
        ("mass_matrix", f"{qargs}, {pargs}",
         "M(q), 6x6 (for tests and linearization; the fast path solves its block form).",
         list(r["M"]), "matrix"),
        ("energies", f"{qargs}, {qdargs}, {pargs}",
         "(kinetic, potential) energy in J, without the motors' cogging potential.",
         [r["T"], r["V"]], "tuple"),
        ("stiffness_matrix", f"{qargs}, {pargs}",
         "Hessian of the joint potential, 6x6 (N/m, N/rad, N m/rad).", list(r["K"]), "matrix"),
        ("damping_matrix", f"{qargs}, {pargs}",
         "Hessian of the joint dissipation function with respect to q', 6x6.",
         list(r["C"]), "matrix"),
    ]  # fmt: skip
    py = header + "".join("\n\n" + _emit(*f) for f in funcs)
    c_header = (
        "/* Generated by `python -m hdrive_hil.model.derive`: do not edit.\n"
        " *\n"
        " * Bias forces Q(q, q') of the H-drive (see hdrive_hil/model/derive.py), the same\n"
        " * common subexpressions and operation order as bias_forces() in _equations.py.\n"
        f" * sympy {sp.__version__}; included by _fastplant.c.\n"
        " */\n"
        "#include <math.h>\n\n"
        f"#define HD_N_MECH {len(MECH_PARAMS)}\n\n"
    )
    c = c_header + _emit_c(
        "hd_bias_forces",
        "Q(q, q'): minus velocity-product, spring and damper generalized forces.",
        [("s", [str(v) for v in (*q, *qd)]), ("trig", ["sphi", "cphi"]),
         ("p", list(MECH_PARAMS))],
        bias,
    )  # fmt: skip
    return {OUTPUT: py, OUTPUT_C: c}


def generate() -> str:
    """Return the full text of ``_equations.py`` (see :func:`generate_files`)."""
    return generate_files()[OUTPUT]


def main(argv: list[str] | None = None) -> int:
    """Write (or with ``--check`` compare) the generated files; return a process exit code.

    Without sympy it says so in one line and returns 2 before deriving anything.
    """
    args = sys.argv[1:] if argv is None else argv
    if importlib.util.find_spec("sympy") is None:
        print(
            "hdrive-hil: error: regenerating the equations needs sympy (pip install sympy)",
            file=sys.stderr,
        )
        return 2
    files = generate_files()
    if "--check" in args:
        stale = [p for p, t in files.items() if not p.exists() or p.read_text("utf-8") != t]
        for p in stale:
            print(f"{p} is stale: regenerate it")
        if not stale:
            print("up to date")
        return 1 if stale else 0
    for p, t in files.items():
        p.write_text(t, encoding="utf-8")
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
