"""``hil-controller export-c``: the explicit law as a dependency-free C99 library.

Output (``--out DIR``): ``explicit_law.h`` (types, the API, the table declarations, sizes), ``explicit_law.c``
(the kernel: parameter map, per-partition tree descent, exact region test, Algorithm 1's comparison of
full costs, the out-of-domain result, the LQR fallback law) and one ``el_<sub>_<mode>.c`` per table with
its static const arrays. No heap, nothing from libm but ``fabs``, no global mutable state.

The kernel is :func:`controllers.hybrid.lookup_kernel.evaluate` statement for statement (same loops, same
order of the floating-point operations), so in double precision it returns the same region and the
same input. ``--float32`` stores the region data (rows, laws, costs, tree planes) as float and keeps
the arithmetic and the parameter map in double: it halves the flash, and the agreement is measured
(``hil bench controller --c --float32``).

Why the arrays are string literals: the tables hold ~7 million numbers; as decimal initialisers gcc
takes ~40 s and ~340 MB per million of them, as one character-array literal per table (the bytes of the
host's IEEE 754 doubles, read back through a union) ~4 s. The layout is the exporting host's
(little-endian x86-64 and AArch64 alike); ``el_check`` tells a target whose byte order differs. The
literals exceed C99's minimum of 4095 characters, which gcc and clang accept (``-Wno-overlength-strings``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.hybrid.automaton import Mode
from controllers.hybrid.explicit import INSIDE_TOL, MANIFOLD_TOL, SUBSYSTEMS, TIE_TOL, Table
from controllers.hybrid.mpc import _MODE_INDEX, HybridSpecs, build_specs, contact_stiffness, theta_force_min
from controllers.hybrid.parametric import RefLayout
from controllers.hybrid.tables import TableError, default_table_path, header_path, load_tables
from controllers.model import VehicleModel
from hil.links.cbuild import BuildError, compile_c, find_compiler

__all__ = ["ExportResult", "export_c", "export_main", "c_compiler", "table_c_name", "CFLAGS"]

MAGIC_INT = 0x454C3031  # "EL01": the first int of every index array, read back by el_check
MAGIC_REAL = 1.5  # the first value of every real array
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wno-overlength-strings")
# the kernel at -O3 (no fast-math: the same IEEE operations in the same order; 13 % fewer instructions
# than -O2 on lon under callgrind), the table objects (data only) at CFLAGS
KERNEL_CFLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra")
_CHUNK = 1024  # bytes per string-literal line


def c_compiler() -> str | None:
    """The system C compiler (hil.links.cbuild's choice: $CC, else cc, gcc or clang on PATH), or None."""
    return find_compiler().path


def table_c_name(key: str) -> str:
    """'lon/FF' -> 'el_lon_ff' (the C object of that table)."""
    return "el_" + key.replace("/", "_").lower()


@dataclass
class ExportResult:
    """Files written and the sizes ``size`` measured on the compiled objects (bytes; None without cc)."""

    out: Path
    files: list[Path]
    float32: bool
    flash_bytes: int | None
    ram_bytes: int | None
    sizes: dict[str, tuple[int, int, int]]  # object -> (text, data, bss)


_ESC = {i: (chr(i) if 32 <= i < 127 and chr(i) not in '\\"?' else f"\\{i:03o}") for i in range(256)}


def _literal(data: bytes) -> str:
    """``data`` as adjacent C string literals, one line per _CHUNK bytes (3-digit octal escapes, so a
    following digit is never read into an escape; '?' escaped against trigraphs)."""
    lines = []
    for i in range(0, len(data), _CHUNK):
        lines.append('"' + data[i : i + _CHUNK].decode("latin-1").translate(_ESC) + '"')
    return "\n".join(lines)


class _Blob:
    """One typed array of a table, filled piece by piece; offsets in elements."""

    def __init__(self, dtype: type, magic: float | int) -> None:
        self.dtype = np.dtype(dtype)
        self.parts: list[np.ndarray] = [np.array([magic], dtype=self.dtype)]
        self.n = 1

    def add(self, a: np.ndarray) -> int:
        a = np.ascontiguousarray(np.asarray(a).ravel(), dtype=self.dtype)
        off = self.n
        self.parts.append(a)
        self.n += a.size
        return off

    def sum(self) -> int:
        """el_check's checksum of the array: the sum of its bytes as 32-bit words, modulo 2^32."""
        data = np.concatenate(self.parts).astype(self.dtype.newbyteorder("="), copy=False).tobytes()
        data += b"\0" * (-len(data) % 4)
        return int(np.frombuffer(data, dtype=np.uint32).sum(dtype=np.uint64) % (1 << 32))

    def c(self, name: str, ctype: str) -> str:
        data = np.concatenate(self.parts).astype(self.dtype.newbyteorder("="), copy=False).tobytes()
        return (
            f"static const union {{ unsigned char b[{len(data)}]; {ctype} a[{self.n}]; }} {name} = {{\n"
            f"{_literal(data)}\n}};\n"
        )


def _table_source(key: str, t: Table, float32: bool) -> tuple[str, dict[str, int]]:
    """The .c file of one table and its dimensions."""
    k = t.kernel()
    cname = table_c_name(key)
    pm = _Blob(np.float64, MAGIC_REAL)
    rg = _Blob(np.float32 if float32 else np.float64, MAGIC_REAL)
    fl = _Blob(np.float32, MAGIC_REAL)
    ix = _Blob(np.int32, MAGIC_INT)
    d, nv = k.Zv.shape
    tdim = k.Tt.shape[0]
    n = int(k.ptr.size - 1)
    n_screen = int(k.screen_row.shape[1])
    n_pd = int(k.pdir.shape[0] // max(int(k.roots.size), 1))
    n_fd = int(k.flo.shape[1])
    screen_rows = k.screen_row.ravel()
    for a in (k.ptr, k.part, k.roots, k.child, k.leaf_ptr, k.leaf_ids, screen_rows):
        if a.size and (a.max() >= 2**31 or a.min() < -(2**31)):
            raise ValueError(f"{key}: index beyond int32")
    for a in (k.flo, k.fhi, k.fpm):  # float32 values (search_tree.LeafFilters), kept exactly
        if np.any(a.astype(np.float32).astype(float) != a):
            raise ValueError(f"{key}: filter bounds are not float32 values")
    off = {
        "zval": pm.add(k.zval),
        "Tt": pm.add(k.Tt),
        "v_c": pm.add(k.v_c),
        "fdir": pm.add(k.fdir),
        "pdir": pm.add(k.pdir),
        "plo": pm.add(k.plo),
        "phi": pm.add(k.phi),
        "Hc": rg.add(k.Hc),
        "Kc": rg.add(k.Kc),
        "law": rg.add(k.law),
        "seq": rg.add(k.seq),
        "plane": rg.add(k.plane),
        "flo": fl.add(k.flo),
        "fhi": fl.add(k.fhi),
        "fpm": fl.add(k.fpm),
        "zptr": ix.add(k.zptr),
        "zidx": ix.add(k.zidx),
        "ptr": ix.add(k.ptr),
        "part": ix.add(k.part),
        "roots": ix.add(k.roots),
        "child": ix.add(k.child),
        "leaf_ptr": ix.add(k.leaf_ptr),
        "leaf_ids": ix.add(k.leaf_ids),
        "screen_row": ix.add(screen_rows),
        "seq_index": ix.add(t.seq_index),
        "complete": ix.add(
            np.ones(t.seq_index.size) if t.complete is None else np.asarray(t.complete, dtype=np.int32)
        ),
    }
    dims = {
        "nv": nv,
        "d": d,
        "t": tdim,
        "n_regions": n,
        "n_partitions": int(k.roots.size),
        "n_screen": n_screen,
        "max_leaf": int(np.diff(k.leaf_ptr).max()) if k.leaf_ptr.size > 1 else 1,
        "n_fdir": n_fd,
    }
    p, r, f, i = f"{cname}_pm", f"{cname}_rg", f"{cname}_fl", f"{cname}_ix"

    def ptr(blob: str, field: str) -> str:
        return f"{blob}.a + {off[field]}"

    src = [
        f"/* explicit-law table {key}: {n} regions in {dims['n_partitions']} partitions (generated by"
        " hil-controller export-c; do not edit) */",
        '#include "explicit_law.h"',
        "",
        pm.c(p, "double"),
        rg.c(r, "el_real"),
        fl.c(f, "float"),
        ix.c(i, "int32_t"),
        f"const el_table {cname} = {{",
        f'    "{key}", {nv}, {d}, {tdim}, {n}, {dims["n_partitions"]}, {n_screen}, {n_pd}, {n_fd},',
        f"    {p}.a, {i}.a, {r}.a, {f}.a,",
        f"    {{{pm.n}, {rg.n}, {fl.n}, {ix.n}}}, {{{pm.sum()}u, {rg.sum()}u, {fl.sum()}u, {ix.sum()}u}},",
        f"    {ptr(p, 'zval')}, {ptr(i, 'zptr')}, {ptr(i, 'zidx')}, {ptr(p, 'Tt')}, {ptr(p, 'v_c')},",
        f"    {ptr(r, 'Hc')}, {ptr(r, 'Kc')}, {ptr(r, 'law')}, {ptr(r, 'seq')}, {ptr(r, 'plane')},",
        f"    {ptr(p, 'fdir')}, {ptr(f, 'flo')}, {ptr(f, 'fhi')}, {ptr(f, 'fpm')},",
        f"    {ptr(p, 'pdir')}, {ptr(p, 'plo')}, {ptr(p, 'phi')},",
        f"    {ptr(i, 'ptr')}, {ptr(i, 'part')}, {ptr(i, 'roots')}, {ptr(i, 'child')}, {ptr(i, 'leaf_ptr')},",
        f"    {ptr(i, 'leaf_ids')}, {ptr(i, 'screen_row')}, {ptr(i, 'seq_index')}, {ptr(i, 'complete')},",
        f"    {float(k.u_max)!r}, {float(k.R_p)!r}",
        "};",
        "",
    ]
    return "\n".join(src), dims


def _fallback_source(specs: HybridSpecs) -> str:
    """C data of HybridMPC.fallback: per subsystem and mode, K (terminal LQR gain), S and L."""
    rows = []
    for sub in SUBSYSTEMS:
        spec = getattr(specs, sub)
        for mode in (Mode.FF, Mode.PI):
            ms = spec.modes[mode]
            K = np.zeros(4)
            S = np.zeros(4)
            K[: spec.pwa.n] = ms.terminal.K[0]
            S[: spec.pwa.n] = ms.S[:, 0]
            pin = 1 if (mode is Mode.PI and sub == "lon") else 0
            rows.append(
                f"    {{ /* {sub}/{mode.value} */ {spec.pwa.n}, {_MODE_INDEX[mode]}, {pin}, "
                f"{{{', '.join(repr(float(x)) for x in K)}}}, {{{', '.join(repr(float(x)) for x in S)}}}, "
                f"{float(ms.L[0, 0])!r}, {float(spec.u_max)!r} }},"
            )
    return "\n".join(rows)


def _model_source(specs: HybridSpecs) -> str:
    """C initialiser of el_model (the constants of mpc.py's reference functions)."""
    m, cfg = specs.model, specs.config
    bp, _, cp = m.attitude("pitch")
    br, _, cr = m.attitude("roll")
    mg = m.m * m.g
    vals = [
        m.m, m.g, m.Ts, m.dx_min, bp, cp, br, cr, contact_stiffness(m),
        m.lambda_lon_ff, m.lambda_lat_ff, m.lambda_lat_pi, m.lambda_alt_ff, m.lambda_alt_pi,
        cfg.force_default,
        -mg * (theta_force_min(m, cfg) - cfg.theta_margin),
        mg * (cfg.theta_contact_max - cfg.theta_margin),
        cfg.governor, cfg.governor_alt, cfg.x_ff_margin,
    ]  # fmt: skip
    return "    " + ", ".join(repr(float(x)) for x in vals) + f", {m.N}"


_HEADER = """\
/* explicit_law.h: the explicit hybrid MPC of aerial-hil as a dependency-free C99 library.
 *
 * Generated by `hil-controller export-c` from {table} (do not edit).
 * Problem fingerprint: {fingerprint}
 * Storage: {storage}.
 * Sizes measured with `size` on the objects compiled with `cc {cflags}` (the kernel, explicit_law.c, with -O3):
 *   {sizes}
 *
 * One table per subsystem (lon, lat, alt) and first mode (FF, PI). Input: the raw parameter
 * v = [x0; vec(mref)] of controllers/hybrid/parametric.py (vec(mref) = y_ref (2, N, ny) row-major,
 * u_ref (2, N), x_term (2, n), p (2)). el_evaluate maps v to the mp-QP parameters zeta = Zv v and
 * theta = T'(v - v_c) (status EL_OFF_MANIFOLD when v is off the table's reference manifold), descends
 * each partition's hyperplane tree, tests the leaf's regions H zeta <= K exactly and keeps the region of
 * least full cost (Algorithm 1: ties within EL_TIE_TOL to the smaller u' R_p u). Out of domain (no region
 * holds the state, or off the manifold), u0 is the caller's previous input and the status says which:
 * the caller applies its fallback, e.g. el_fallback (the mode's saturated LQR law).
 * No heap, no global mutable state, nothing from libm but fabs; reentrant.
 */
#ifndef EXPLICIT_LAW_H
#define EXPLICIT_LAW_H

#include <stdint.h>

#define EL_FLOAT32 {float32}
#if EL_FLOAT32
typedef float el_real; /* region rows, laws, costs, tree planes (the parameter map stays double) */
#else
typedef double el_real;
#endif

#define EL_N {N}
#define EL_INSIDE_TOL {inside_tol!r} /* region membership: H zeta <= K + tol (unit rows) */
#define EL_TIE_TOL {tie_tol!r}    /* relative cost tie */
#define EL_MANIFOLD_TOL {manifold_tol!r}
#define EL_D_MAX {d_max}
#define EL_T_MAX {t_max}
#define EL_NV_MAX {nv_max}
#define EL_LEAF_MAX {leaf_max} /* entries of the largest leaf: el_evaluate's hit buffer (int32, on the stack) */
#define EL_FDIR_MAX {fdir_max}

enum {{ EL_OFF_MANIFOLD = -1, EL_NO_REGION = 0, EL_OK = 1 }};

typedef struct {{
    const char *name; /* "lon/FF" */
    int32_t nv, d, t, n_regions, n_partitions, n_screen, n_pdir, n_fdir;
    const double *magic_pm;
    const int32_t *magic_ix;
    const el_real *magic_rg;
    const float *magic_fl;
    uint32_t n_words[4];  /* elements of the four arrays: double, el_real, float, int32 */
    uint32_t checksum[4]; /* their bytes summed as little-endian 32-bit words, mod 2^32 (el_check) */
    const double *zval;          /* zeta = Zv v by the nonzeros of Zv's rows: zval, zidx in zptr[i] .. zptr[i + 1] - 1 */
    const int32_t *zptr, *zidx;
    const double *Tt, *v_c;      /* (t, nv), (nv): theta = T'(v - v_c) */
    const el_real *Hc, *Kc;      /* region r: rows ptr[r] .. ptr[r + 1] - 1 of (rows, d) and (rows) */
    const el_real *law;          /* (n, 2 + 2 d + d (d + 1) / 2): G0, g, F0 (d), then per row i: f_i, Qu_ii .. Qu_i,d-1
                                    (Q's upper triangle, off-diagonals doubled) -- u0 = F0 zeta + G0,
                                    J = zeta'Q zeta + f'zeta + g */
    const el_real *seq;          /* (partitions, 1 + t + t (t + 1) / 2): y0, y, Y's upper triangle (doubled off the
                                    diagonal) -- theta'Y theta + y'theta + y0 */
    const el_real *plane;        /* tree node c: plane[c (d + 1) ..] zeta <= plane[c (d + 1) + d] -> child[2 c] */
    const double *fdir;          /* (leaves, n_fdir, d): leaf l's filter directions */
    const float *flo, *fhi, *fpm;/* (leaf entries, n_fdir): its region's intervals along them (sorted by the first
                                    lower end); per entry the running max of the first upper end */
    const double *pdir, *plo, *phi; /* (partitions, n_pdir, d), (partitions, n_pdir) x 2: partition bounds */
    const int32_t *ptr, *part, *roots, *child, *leaf_ptr, *leaf_ids, *screen_row;
    const int32_t *seq_index;    /* per partition: index into the mode sequences */
    const int32_t *complete;     /* per partition: 1 when its exploration finished */
    double u_max, R_p;
}} el_table;

typedef struct {{
    int status;        /* EL_OK, EL_NO_REGION, EL_OFF_MANIFOLD */
    int32_t region;    /* table region, -1 out of domain */
    int32_t partition; /* partition of the region, -1 */
    int32_t sequence;  /* mode-sequence index (controllers/hybrid/mpc.py mode_sequences), -1 */
    int32_t n_hits;    /* regions that hold the state */
    double u0;         /* input, saturated at u_max; u_prev out of domain */
    double cost;       /* full cost J of the region (parameter-only terms included) */
}} el_result;

typedef struct {{
    int32_t n, mode, pin_x; /* state size; 0 FF, 1 PI; lon PI: x, xdot read as zero error */
    double K[4], S[4], L, u_max;
}} el_fallback_law;

{externs}
extern const el_fallback_law el_fallback_laws[6]; /* lon FF, lon PI, lat FF, lat PI, alt FF, alt PI */

/* What the parameter map needs of the model and the MPC config (controllers/model.py, mpc.py MPCConfig). */
typedef struct {{
    double m, g, Ts, dx_min;
    double b_pitch, c_pitch, b_roll, c_roll, contact_stiffness; /* 1/s^2 */
    double lambda_lon_ff, lambda_lat_ff, lambda_lat_pi, lambda_alt_ff, lambda_alt_pi; /* 1/s */
    double force_default, force_lo, force_hi; /* N: the PI force reference and its admissible range */
    double governor, governor_alt, x_ff_margin; /* m */
    int32_t N;
}} el_model_params;
extern const el_model_params el_model;

/* The mission reference in the subsystem's coordinates (mpc.py's Reference): x is the paper's pad-to-
 * surface coordinate (m, <= 0 at the surface), y, z NED (m), velocities m/s, force F_x (N; has_force 0:
 * the default force). */
typedef struct {{
    double x, y, z, vx, vy, vz, force;
    int has_force;
}} el_reference;

/* v = [x0; vec(mref)] of mpc.py's lon_reference / lat_reference / alt_reference (lengths
 * EL_NV_LON, EL_NV_LAT, EL_NV_ALT): the raw parameter el_evaluate takes. */
#define EL_NV_LON {nv_lon}
#define EL_NV_LAT {nv_lat}
#define EL_NV_ALT {nv_alt}
void el_lon_parameters(const el_reference *ref, const double x0[4], double *v);
void el_lat_parameters(const el_reference *ref, const double x0[4], double *v);
void el_alt_parameters(const el_reference *ref, const double x0[2], double *v);
/* mpc.py's force_reference: the PI force to track (N). */
double el_force_reference(const el_reference *ref);

/* 0 when the table's arrays read back as written (byte order and float format of the exporting host)
   and their checksums match (every byte of the table is read: it also pages the table in). */
int el_check(const el_table *t);
/* zeta (d) and theta (t) of v; 1 on the table's manifold, 0 off it. */
int el_parameters(const el_table *t, const double *v, double *zeta, double *theta);
/* The explicit law at v: part = one partition to search, or -1 for all (the sequence choice). */
int el_evaluate(const el_table *t, const double *v, int32_t part, double u_prev, el_result *res);
/* The partition of a mode-sequence index in the table, -1 when the table has none. */
int32_t el_partition_of(const el_table *t, int32_t sequence_index);
/* HybridMPC.fallback: u = L p - K (x0 - S p), saturated; p = the terminal parameter of the mode. */
double el_fallback(const el_fallback_law *f, const double *x0, double p);

#endif
"""

_KERNEL = """\
/* explicit_law.c: the kernel (controllers/hybrid/lookup_kernel.py's evaluate, in C). Generated. */
#include <math.h>
#include "explicit_law.h"

static uint32_t words_sum(const void *p, uint32_t n_bytes)
{
    const unsigned char *b = (const unsigned char *)p;
    uint32_t s = 0, i;
    for (i = 0; i + 3 < n_bytes; i += 4)
        s += (uint32_t)b[i] | ((uint32_t)b[i + 1] << 8) | ((uint32_t)b[i + 2] << 16) | ((uint32_t)b[i + 3] << 24);
    return s;
}

int el_check(const el_table *t)
{
    if (!(t->magic_pm[0] == 1.5 && t->magic_ix[0] == 0x454C3031 && t->magic_rg[0] == (el_real)1.5 &&
          t->magic_fl[0] == 1.5f))
        return -1;
    if (words_sum(t->magic_pm, t->n_words[0] * (uint32_t)sizeof(double)) != t->checksum[0] ||
        words_sum(t->magic_rg, t->n_words[1] * (uint32_t)sizeof(el_real)) != t->checksum[1] ||
        words_sum(t->magic_fl, t->n_words[2] * (uint32_t)sizeof(float)) != t->checksum[2] ||
        words_sum(t->magic_ix, t->n_words[3] * (uint32_t)sizeof(int32_t)) != t->checksum[3])
        return -2;
    return 0;
}

static int parameters(const el_table *t, const double *v, double *zeta, double *theta)
{
    const int32_t d = t->d, nt = t->t, nv = t->nv;
    double dv[EL_NV_MAX];
    double dd = 0.0, tt = 0.0, lim;
    int32_t i, j;
    for (i = 0; i < d; i++) {
        double s = 0.0;
        for (j = t->zptr[i]; j < t->zptr[i + 1]; j++) s += t->zval[j] * v[t->zidx[j]];
        zeta[i] = s;
    }
    for (j = 0; j < nv; j++) {
        double dj = v[j] - t->v_c[j];
        dv[j] = dj;
        dd += dj * dj;
    }
    for (i = 0; i < nt; i++) { /* four partial sums (the Python kernel's order): independent, so they pipeline */
        const double *T = t->Tt + (int64_t)i * nv;
        const int32_t n4 = nv - nv % 4;
        double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0, s;
        for (j = 0; j < n4; j += 4) {
            s0 += T[j] * dv[j];
            s1 += T[j + 1] * dv[j + 1];
            s2 += T[j + 2] * dv[j + 2];
            s3 += T[j + 3] * dv[j + 3];
        }
        for (j = n4; j < nv; j++) s0 += T[j] * dv[j];
        s = (s0 + s1) + (s2 + s3);
        theta[i] = s;
        tt += s * s;
    }
    lim = EL_MANIFOLD_TOL * (1.0 + dd);
    /* |d - T theta|^2 = |d|^2 - |theta|^2 (T orthonormal); a non-finite v is off the manifold too */
    return !(dd - tt > lim * lim + 1e-12 || !(dd < INFINITY));
}

int el_parameters(const el_table *t, const double *v, double *zeta, double *theta)
{
    return parameters(t, v, zeta, theta);
}

static double dot(const double *a, const double *z, int32_t d)
{
    double s = 0.0;
    int32_t i;
    for (i = 0; i < d; i++) s += a[i] * z[i];
    return s;
}

/* s + h'z summed left to right (the loop's order: the Python kernel's), unrolled for the tables' dimensions */
static double acc_dot(double s, const el_real *h, const double *z, int32_t d)
{
    int32_t i;
    switch (d) {
    case 8:
        return ((((((((s + h[0] * z[0]) + h[1] * z[1]) + h[2] * z[2]) + h[3] * z[3]) + h[4] * z[4]) + h[5] * z[5]) +
                 h[6] * z[6]) +
                h[7] * z[7]);
    case 6:
        return ((((((s + h[0] * z[0]) + h[1] * z[1]) + h[2] * z[2]) + h[3] * z[3]) + h[4] * z[4]) + h[5] * z[5]);
    case 4:
        return ((((s + h[0] * z[0]) + h[1] * z[1]) + h[2] * z[2]) + h[3] * z[3]);
    default:
        for (i = 0; i < d; i++) s += h[i] * z[i];
        return s;
    }
}

/* 1 when zeta is in region r by leaf entry e: its screening rows first, then all its rows */
static int inside(const el_table *t, int32_t e, int32_t r, const double *zeta)
{
    const int32_t d = t->d, ns = t->n_screen;
    int32_t q, k;
    for (q = e * ns; q < (e + 1) * ns; q++) {
        const int32_t row = t->screen_row[q];
        if (acc_dot(-(double)t->Kc[row], t->Hc + (int64_t)row * d, zeta, d) > EL_INSIDE_TOL) return 0;
    }
    for (k = t->ptr[r]; k < t->ptr[r + 1]; k++)
        if (acc_dot(-(double)t->Kc[k], t->Hc + (int64_t)k * d, zeta, d) > EL_INSIDE_TOL) return 0;
    return 1;
}

int el_evaluate(const el_table *t, const double *v, int32_t part, double u_prev, el_result *res)
{
    double zeta[EL_D_MAX], theta[EL_T_MAX];
    int32_t hits[EL_LEAF_MAX];
    double fs[EL_FDIR_MAX], J_seq = 0.0;
    const int32_t d = t->d, nt = t->t, npd = t->n_pdir, nfd = t->n_fdir;
    int32_t p, p0, p1, nh = 0, best = -1, i, k, m;
    double J_min = INFINITY, u_opt = u_prev, J_best = INFINITY;
    res->u0 = u_prev;
    res->region = res->partition = res->sequence = -1;
    res->n_hits = 0;
    res->cost = INFINITY;
    if (!parameters(t, v, zeta, theta)) {
        res->status = EL_OFF_MANIFOLD;
        return EL_OFF_MANIFOLD;
    }
    if (part < 0) {
        p0 = 0;
        p1 = t->n_partitions;
    } else {
        p0 = part;
        p1 = part + 1;
    }
    for (p = p0; p < p1; p++) {
        int32_t c = t->roots[p], lf, e0, e1, lo, hi, j, nl = 0, a;
        double s0;
        for (m = 0; m < npd; m++) { /* the partition's bounds: outside one, no region of p holds zeta */
            const int32_t q = p * npd + m;
            const double s = dot(t->pdir + (int64_t)q * d, zeta, d);
            if (s < t->plo[q] || s > t->phi[q]) break;
        }
        if (m < npd) continue;
        while (c >= 0) {
            const el_real *pl = t->plane + (int64_t)c * (d + 1);
            c = (acc_dot(0.0, pl, zeta, d) <= pl[d]) ? t->child[2 * c] : t->child[2 * c + 1];
        }
        lf = -c - 1;
        e0 = t->leaf_ptr[lf];
        e1 = t->leaf_ptr[lf + 1];
        for (m = 0; m < nfd; m++) fs[m] = dot(t->fdir + ((int64_t)lf * nfd + m) * d, zeta, d);
        s0 = fs[0];
        lo = e0; /* the first entry whose interval starts above s0 */
        hi = e1;
        while (lo < hi) {
            const int32_t mid = lo + (hi - lo) / 2;
            if ((double)t->flo[(int64_t)mid * nfd] <= s0)
                lo = mid + 1;
            else
                hi = mid;
        }
        for (j = lo - 1; j >= e0 && (double)t->fpm[j] >= s0; j--) {
            const float *fl = t->flo + (int64_t)j * nfd, *fh = t->fhi + (int64_t)j * nfd;
            if ((double)fh[0] < s0) continue;
            for (m = 1; m < nfd; m++)
                if ((double)fl[m] > fs[m] || (double)fh[m] < fs[m]) break;
            if (m == nfd && inside(t, j, t->leaf_ids[j], zeta)) hits[nl++] = t->leaf_ids[j];
        }
        for (a = 1; a < nl; a++) { /* the leaf's hits in table order */
            const int32_t r = hits[a];
            int32_t b = a - 1;
            while (b >= 0 && hits[b] > r) {
                hits[b + 1] = hits[b];
                b--;
            }
            hits[b + 1] = r;
        }
        if (nl > 0) { /* the partition's parameter-only cost, once: y0 + sum_i theta_i (y_i + sum_j>=i Yu_ij theta_j) */
            const el_real *s = t->seq + (int64_t)p * (1 + nt + nt * (nt + 1) / 2), *q = s + 1 + nt;
            J_seq = s[0];
            for (i = 0; i < nt; i++) {
                double acc = s[1 + i];
                for (k = i; k < nt; k++) acc += *q++ * theta[k];
                J_seq += theta[i] * acc;
            }
        }
        for (a = 0; a < nl; a++) {
            /* Algorithm 1's comparison, in table order (partitions are contiguous id ranges), the order
               the Python kernel compares them in */
            const int32_t r = hits[a];
            const el_real *L = t->law + (int64_t)r * (2 + 2 * d + d * (d + 1) / 2), *q = L + 2 + d;
            double J = J_seq + L[1], u = L[0], tie;
            nh++;
            for (i = 0; i < d; i++) u += L[2 + i] * zeta[i];
            for (i = 0; i < d; i++) { /* + sum_i zeta_i (f_i + sum_j>=i Qu_ij zeta_j) */
                double acc = *q++;
                for (k = i; k < d; k++) acc += *q++ * zeta[k];
                J += zeta[i] * acc;
            }
            tie = EL_TIE_TOL * (1.0 + fabs(J));
            if (J < J_min - tie) {
                J_min = J;
                u_opt = u;
                best = r;
                J_best = J;
            } else if (fabs(J - J_min) <= tie && u * t->R_p * u <= u_opt * t->R_p * u_opt) {
                J_min = J;
                u_opt = u;
                best = r;
                J_best = J;
            }
        }
    }
    res->n_hits = nh;
    if (nh == 0) {
        res->status = EL_NO_REGION;
        return EL_NO_REGION;
    }
    if (u_opt > t->u_max) u_opt = t->u_max;
    if (u_opt < -t->u_max) u_opt = -t->u_max;
    res->status = EL_OK;
    res->u0 = u_opt;
    res->region = best;
    res->partition = t->part[best];
    res->sequence = t->seq_index[res->partition];
    res->cost = J_best;
    return EL_OK;
}

int32_t el_partition_of(const el_table *t, int32_t sequence_index)
{
    int32_t p;
    for (p = 0; p < t->n_partitions; p++)
        if (t->seq_index[p] == sequence_index) return p;
    return -1;
}

double el_fallback(const el_fallback_law *f, const double *x0, double p)
{
    double u = f->L * p;
    int32_t i;
    if (!(p == p) || fabs(p) > 1e300) return 0.0; /* no usable target: level attitude / hover thrust */
    for (i = 0; i < f->n; i++) {
        double e = x0[i] - f->S[i] * p;
        if (!(e == e) || fabs(e) > 1e300 || (f->pin_x && i < 2)) e = 0.0;
        u -= f->K[i] * e;
    }
    if (u > f->u_max) u = f->u_max;
    if (u < -f->u_max) u = -f->u_max;
    return u;
}

const el_fallback_law el_fallback_laws[6] = {
{fallback}
};

const el_model_params el_model = {
{model}
};

static double clamp(double a, double lo, double hi) { return a < lo ? lo : (a > hi ? hi : a); }

static int finite(double a) { return a == a && fabs(a) <= 1.7976931348623157e308; }

/* mpc.py _governed: the terminal target limited to what one horizon can reach */
static double governed(double target, double x0, double v0, double reach, double horizon)
{
    double centre = x0 + v0 * horizon;
    if (!(finite(centre) && finite(target))) return target;
    return clamp(target, centre - reach, centre + reach);
}

double el_force_reference(const el_reference *ref)
{
    double f = ref->has_force ? ref->force : el_model.force_default;
    return finite(f) ? clamp(f, el_model.force_lo, el_model.force_hi) : f;
}

/* v layout: x0 (n), y_ref (2, N, ny), u_ref (2, N), x_term (2, n), p (2) */
void el_lon_parameters(const el_reference *ref, const double x0[4], double *v)
{
    const int N = el_model.N, ny = 5, n = 4;
    const double Ts = el_model.Ts, g = el_model.g, mg = el_model.m * el_model.g;
    const double th_v = -el_model.lambda_lon_ff * ref->vx / g;
    const double F = el_force_reference(ref), th_F = -F / mg;
    double *y = v + n, *u = y + 2 * N * ny, *xt = u + 2 * N, *p = xt + 2 * n;
    double xN, tgt;
    int k, i;
    for (i = 0; i < n; i++) v[i] = x0[i];
    for (k = 0; k < N; k++) {
        double xr = ref->x + ref->vx * Ts * k;
        double *a = y + k * ny, *b = y + (N + k) * ny;
        a[0] = xr; a[1] = ref->vx; a[2] = th_v; a[3] = 0.0; a[4] = 0.0;
        b[0] = xr < 0.0 ? xr : 0.0; b[1] = 0.0; b[2] = th_F; b[3] = 0.0; b[4] = F;
        u[k] = th_v * el_model.b_pitch / el_model.c_pitch;
        u[N + k] = th_F * (el_model.b_pitch - el_model.contact_stiffness) / el_model.c_pitch;
    }
    xN = ref->x + ref->vx * Ts * N;
    tgt = governed(xN, x0[0], x0[1], el_model.governor, N * Ts);
    xt[0] = xN; xt[1] = ref->vx; xt[2] = th_v; xt[3] = 0.0;
    xt[4] = 0.0; xt[5] = 0.0; xt[6] = th_F; xt[7] = 0.0;
    p[0] = tgt < -el_model.x_ff_margin ? tgt : -el_model.x_ff_margin;
    p[1] = th_F;
}

void el_lat_parameters(const el_reference *ref, const double x0[4], double *v)
{
    const int N = el_model.N, ny = 4, n = 4;
    const double Ts = el_model.Ts, g = el_model.g;
    const double lam[2] = {el_model.lambda_lat_ff, el_model.lambda_lat_pi};
    double *y = v + n, *u = y + 2 * N * ny, *xt = u + 2 * N, *p = xt + 2 * n;
    double yN, tgt;
    int k, i;
    for (i = 0; i < n; i++) v[i] = x0[i];
    yN = ref->y + ref->vy * Ts * N;
    tgt = governed(yN, x0[0], x0[1], el_model.governor, N * Ts);
    for (i = 0; i < 2; i++) {
        double ph = lam[i] * ref->vy / g;
        for (k = 0; k < N; k++) {
            double *a = y + (i * N + k) * ny;
            a[0] = ref->y + ref->vy * Ts * k; a[1] = ref->vy; a[2] = ph; a[3] = 0.0;
            u[i * N + k] = ph * el_model.b_roll / el_model.c_roll;
        }
        xt[i * n + 0] = yN; xt[i * n + 1] = ref->vy; xt[i * n + 2] = ph; xt[i * n + 3] = 0.0;
        p[i] = tgt;
    }
}

void el_alt_parameters(const el_reference *ref, const double x0[2], double *v)
{
    const int N = el_model.N, ny = 2, n = 2;
    const double Ts = el_model.Ts;
    const double lam[2] = {el_model.lambda_alt_ff, el_model.lambda_alt_pi};
    double *y = v + n, *u = y + 2 * N * ny, *xt = u + 2 * N, *p = xt + 2 * n;
    double zN, tgt;
    int k, i;
    for (i = 0; i < n; i++) v[i] = x0[i];
    zN = ref->z + ref->vz * Ts * N;
    tgt = governed(zN, x0[0], x0[1], el_model.governor_alt, N * Ts);
    for (i = 0; i < 2; i++) {
        for (k = 0; k < N; k++) {
            double *a = y + (i * N + k) * ny;
            a[0] = ref->z + ref->vz * Ts * k; a[1] = ref->vz;
            u[i * N + k] = -el_model.m * lam[i] * ref->vz;
        }
        xt[i * n + 0] = zN; xt[i * n + 1] = ref->vz;
        p[i] = tgt;
    }
}
"""


def _object_sizes(objdir: Path, sources: list[Path]) -> dict[str, tuple[int, int, int]]:
    """Compile each source to ``objdir/<stem>.o`` (hil.links.cbuild) and read ``size`` (text, data, bss)."""
    size = shutil.which("size")
    objdir.mkdir(exist_ok=True)
    res = {}
    for src in sources:
        flags = KERNEL_CFLAGS if src.name == "explicit_law.c" else CFLAGS
        obj = compile_c(
            [src], objdir / (src.stem + ".o"), flags=flags[1:], object_only=True, with_mavlink=False
        )
        if size is None:
            continue
        line = subprocess.run([size, str(obj)], check=True, capture_output=True, text=True).stdout
        text, data, bss = (int(x) for x in line.splitlines()[1].split()[:3])
        res[src.name] = (text, data, bss)
    return res


def export_c(
    out: str | Path,
    float32: bool = False,
    table_path: str | Path | None = None,
    model: VehicleModel | None = None,
    measure: bool = True,
    keep_objects: bool = False,
) -> ExportResult:
    """Write the C library for the tables of ``table_path`` (default: the shipped ones) into ``out``.

    Raises :class:`TableError` (one line) for a table the Python loader refuses (fingerprint, model,
    checksum). ``measure``: compile the objects with the system cc and record their ``size`` figures
    in the header (the header is written again with them); ``keep_objects``: leave them in ``out/obj``."""
    model = VehicleModel() if model is None else model
    specs = build_specs(model)
    path = Path(table_path) if table_path else default_table_path(model.N)
    tables = load_tables(path, specs)
    import json

    fingerprint = json.loads(header_path(path).read_text()).get("fingerprint", "")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    dims_all: list[dict[str, int]] = []
    names = []
    for sub in SUBSYSTEMS:
        for mode in (Mode.FF, Mode.PI):
            t = tables[sub].get(mode)
            if t is None:
                continue
            key = f"{sub}/{mode.value}"
            src, dims = _table_source(key, t, float32)
            f = out / f"{table_c_name(key)}.c"
            f.write_text(src)
            files.append(f)
            dims_all.append(dims)
            names.append(table_c_name(key))
    kern = out / "explicit_law.c"
    kern.write_text(
        _KERNEL.replace("{fallback}", _fallback_source(specs)).replace("{model}", _model_source(specs))
    )
    files.insert(0, kern)
    hdr = out / "explicit_law.h"

    def header(sizes: str) -> str:
        return _HEADER.format(
            table=path.name,
            fingerprint=fingerprint,
            storage=(
                "float32 region data, double arithmetic and parameter map" if float32 else "double throughout"
            ),
            cflags=" ".join(CFLAGS),
            sizes=sizes,
            float32=1 if float32 else 0,
            N=model.N,
            inside_tol=INSIDE_TOL,
            tie_tol=TIE_TOL,
            manifold_tol=MANIFOLD_TOL,
            d_max=max(x["d"] for x in dims_all),
            t_max=max(x["t"] for x in dims_all),
            nv_max=max(x["nv"] for x in dims_all),
            leaf_max=max(x["max_leaf"] for x in dims_all),
            fdir_max=max(x["n_fdir"] for x in dims_all),
            externs="\n".join(f"extern const el_table {n};" for n in names),
            nv_lon=4 + RefLayout(model.N, 5, 4).size,
            nv_lat=4 + RefLayout(model.N, 4, 4).size,
            nv_alt=2 + RefLayout(model.N, 2, 2).size,
        )

    hdr.write_text(header("not measured"))
    d_max, t_max = max(x["d"] for x in dims_all), max(x["t"] for x in dims_all)
    nv_max, f_max = max(x["nv"] for x in dims_all), max(x["n_fdir"] for x in dims_all)
    stack = 8 * (d_max + t_max + nv_max + f_max) + 4 * max(x["max_leaf"] for x in dims_all)
    files.insert(0, hdr)
    sizes: dict[str, tuple[int, int, int]] = {}
    flash = ram = None
    if measure and c_compiler() is not None:
        sizes = _object_sizes(out / "obj", files[1:])
        if sizes:
            flash = sum(s[0] + s[1] for s in sizes.values())  # code + const data (+ initialised data)
            ram = sum(s[1] + s[2] for s in sizes.values())  # initialised + zeroed data
            per = ", ".join(f"{k} {v[0]}" for k, v in sizes.items())
            hdr.write_text(
                header(
                    f"flash (text + data) {flash} bytes, RAM (data + bss) {ram} bytes; text per object: {per}"
                    f"\n *   (plus the caller's stack: el_evaluate's arrays take {stack} bytes: zeta, theta, v - v_c,"
                    " the leaf filters' sums and one leaf's hit buffer)"
                )
            )
        if not keep_objects:
            shutil.rmtree(out / "obj", ignore_errors=True)
    return ExportResult(out, files, float32, flash, ram, sizes)


def export_main(argv: list[str] | None = None) -> int:
    """``hil-controller export-c``: write the explicit law as a C99 library."""
    import argparse

    p = argparse.ArgumentParser(prog="hil-controller export-c", description=export_main.__doc__)
    p.add_argument("--out", default="explicit_law_c", help="output directory (default ./explicit_law_c)")
    p.add_argument("--float32", action="store_true", help="store the region data as float")
    p.add_argument("--table", help="table file (default: the shipped controllers/data/...)")
    p.add_argument("--model", help="VehicleModel overrides (YAML) the table must have been built for")
    args = p.parse_args(argv)
    try:
        model = VehicleModel.from_yaml(args.model) if args.model else VehicleModel()
        res = export_c(args.out, args.float32, args.table, model)
    except (TableError, ValueError) as exc:
        sys.stderr.write(f"hil-controller export-c: {exc}\n")
        return 2
    except (OSError, subprocess.CalledProcessError, BuildError) as exc:
        sys.stderr.write(f"hil-controller export-c: {exc}\n")
        return 1
    summary: dict[str, Any] = {
        "out": str(res.out),
        "files": [f.name for f in res.files],
        "float32": res.float32,
        "flash_bytes": res.flash_bytes,
        "ram_bytes": res.ram_bytes,
    }
    import json

    sys.stdout.write(json.dumps(summary) + "\n")
    return 0
