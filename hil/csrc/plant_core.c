/*
 * plant_core.c -- the compiled core of hil.plant.PlantEmulator (loaded with ctypes by hil/cplant.py).
 *
 * The same discrete-event modal integrator as PlantEmulator.advance / sample / command /
 * _apply_arrivals, operation for operation, so that the modal state z is the Python one to the last
 * bit wherever the C library functions (exp, sin, cos, hypot, floor, ceil) are those Python uses:
 *
 *   - one mode per complex-conjugate pair (weight 2 folded into the output matrix), every real mode;
 *   - events of a step [t0, t1]: t0, t1, the force arrivals inside, the road breakpoints under the
 *     front wheel and (shifted by the wheelbase delay d) under the rear wheel;
 *   - per step: z(t1) = E(t0) (z(t0) + b(t0+)/lambda) + (J - b(t1-))/lambda (+ the first-order-hold
 *     terms F of smooth road sections), J the sum of e^{lambda (t1 - s)} times the jump of the modal
 *     input at each event s;
 *   - commands: a queue sorted by (arrival, issue index), stable for equal keys; newest wins; the
 *     force is saturated at +-umax.
 *
 * Complex arithmetic is <complex.h>'s, except the division, which is CPython's (_Py_c_quot), and
 * exp, which is CPython's cmath.exp formula (exp(re) cos(im), exp(re) sin(im)).
 *
 * Roads: PC_ROAD_GRID (vehicle.road.RandomRoad: piecewise-constant velocity on its knot grid),
 * PC_ROAD_BUMP (vehicle.road.Bump: a smooth window) and PC_ROAD_DRIVEN (vehicle.road.DrivenRoad: a
 * varying speed; each wheel at its own road position s(t) - offset, velocity dz/ds * v(t), the
 * breakpoints of both wheels precomputed by hil/cplant.py with DrivenRoad's own formulas).
 *
 * Errors are negative return codes (PC_ERR_*); nothing is printed.  C99, no dependencies beyond libm.
 */

#include <complex.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define PC_NX 8          /* states of the half-car */
#define PC_MAXM 8        /* modes */
#define PC_QCAP 64       /* pending commands */
#define PC_MAXW 64       /* smooth windows */

#define PC_TWOPI (2.0 * 3.141592653589793)   /* 2.0 * math.pi */

#define PC_ROAD_GRID 0
#define PC_ROAD_BUMP 1
#define PC_ROAD_DRIVEN 2   /* vehicle.road.DrivenRoad: a spatial road (grid or bump) under a speed profile */

#define PC_OK 0
#define PC_ERR_ROAD (-1)      /* road velocity requested outside the profile (time in error_time) */
#define PC_ERR_QUEUE (-2)     /* more than PC_QCAP commands pending */
#define PC_ERR_NOMEM (-3)     /* an event buffer could not grow */
#define PC_ERR_ARGS (-4)      /* bad arguments */

typedef struct {
    double a;       /* arrival time */
    double j;       /* issue index (sample number) */
    double u0, u1;  /* commanded forces (before saturation) */
} pc_cmd_t;

typedef struct {
    int nm;
    double complex lam[PC_MAXM], minv[PC_MAXM], bw0[PC_MAXM], bw1[PC_MAXM], bu0[PC_MAXM], bu1[PC_MAXM];
    double complex out[PC_NX * PC_MAXM];   /* x = Re(out @ z), row-major */
    double complex z[PC_MAXM];
    double complex bu[PC_MAXM];            /* modal input of the saturated force acting */
    int bu_valid;                          /* bu is of the command now acting */
    double complex E0[PC_MAXM];            /* e^{lambda h} of the last step length */
    double E0_h;
    int E0_valid;
    double Ts, umax, d, max_substep;
    long long k;
    double u0, u1, u_index;
    pc_cmd_t q[PC_QCAP];
    int nq;
    /* road */
    int road;
    double gv, gx0, gdx, glo, ghi;        /* grid: speed, first knot, step, lo - tol, hi + tol */
    double *vk;                            /* velocity on each grid interval */
    long nvk;
    double *knots;                         /* knot times (x0 + dx k)/v, strictly increasing */
    long nknots;
    double bts, bte, bamp, bT;             /* bump */
    /* driven road: the speed profile (knots, speeds, accelerations, positions), the surface (dgrid: slopes
       on a grid; else a bump x0..x1 of height dh, length dlen), the rear's offset, both wheels' breakpoints */
    long dnp;
    double *dt, *dv, *da, *dpos;
    int dgrid;
    double dxs, ddx, dlo, dhi, dx0, dx1, dh, dlen, doff;
    double *dslope;
    long nslope;
    double *dbf, *dbr;
    long nbf, nbr;
    int nwin;
    double wlo[PC_MAXW], whi[PC_MAXW];
    /* event buffers */
    double *ev, *edges;
    unsigned char *foh;
    size_t cap_ev, cap_edges;
    double error_time;
    double *io;                            /* caller's buffer: x[8], vel, f0, f1 */
} pc_t;

/* ------------------------------------------------------------------ complex helpers */
static double complex mk(double re, double im)
{
    union { double complex c; double d[2]; } u;
    u.d[0] = re;
    u.d[1] = im;
    return u.c;
}

/* cmath.exp of a finite argument (CPython's formula) */
static double complex pexp(double complex z)
{
    double l = exp(creal(z));
    return mk(l * cos(cimag(z)), l * sin(cimag(z)));
}

/* CPython's _Py_c_quot (Smith's algorithm) */
static double complex pquot(double complex a, double complex b)
{
    double ar = creal(a), ai = cimag(a), br = creal(b), bi = cimag(b);
    double abr = br < 0 ? -br : br, abi = bi < 0 ? -bi : bi;
    if (abr >= abi) {
        if (abr == 0.0)
            return mk(0.0, 0.0);
        double ratio = bi / br;
        double denom = br + bi * ratio;
        return mk((ar + ai * ratio) / denom, (ai - ar * ratio) / denom);
    }
    if (abi >= abr) {
        double ratio = br / bi;
        double denom = br * ratio + bi;
        return mk((ar * ratio + ai) / denom, (ai * ratio - ar) / denom);
    }
    return mk(NAN, NAN);
}

/* ------------------------------------------------------------------ road */
static int vel(pc_t *p, double t, double *out)
{
    if (p->road == PC_ROAD_GRID) {
        double x = t * p->gv;
        if (x < p->glo || x > p->ghi || x != x) {
            p->error_time = t;
            return PC_ERR_ROAD;
        }
        double fk = floor((x - p->gx0) / p->gdx + 1e-7);
        long kmax = p->nvk - 1;
        long k = fk < 0 ? 0 : (fk > (double)kmax ? kmax : (long)fk);
        *out = p->vk[k];
        return PC_OK;
    }
    if (p->bts <= t && t <= p->bte)
        *out = p->bamp * sin(PC_TWOPI * (t - p->bts) / p->bT);
    else
        *out = 0.0;
    return PC_OK;
}

static long upper_bound(const double *a, long n, double v);

/* SpeedProfile._speed1 / _position1, operation for operation */
static double d_speed(const pc_t *p, double t)
{
    long i = upper_bound(p->dt, p->dnp, t) - 1;
    if (i < 0)
        return p->dv[0];
    if (i >= p->dnp - 1)
        return p->dv[p->dnp - 1];
    return p->dv[i] + p->da[i] * (t - p->dt[i]);
}

static double d_position(const pc_t *p, double t)
{
    if (t < p->dt[0])
        return p->dv[0] * t;
    long i = upper_bound(p->dt, p->dnp, t) - 1;
    double dt = t - p->dt[i];
    if (i >= p->dnp - 1)
        return p->dpos[i] + p->dv[i] * dt;
    return p->dpos[i] + p->dv[i] * dt + 0.5 * p->da[i] * dt * dt;
}

/* DrivenRoad.velocity1 of the wheel `offset` behind the front: _slope_fast(s(t) - offset) * v(t) */
static int dvel(pc_t *p, double t, double offset, double *out)
{
    double x = d_position(p, t) - offset, slope;
    if (p->dgrid) {
        if (x < p->dlo || x > p->dhi || x != x) {
            p->error_time = t;
            return PC_ERR_ROAD;
        }
        double fk = floor((x - p->dxs) / p->ddx + 1e-9);
        long kmax = p->nslope - 1;
        long k = fk < 0 ? 0 : (fk > (double)kmax ? kmax : (long)fk);
        slope = p->dslope[k];
    } else if (p->dx0 <= x && x <= p->dx1) {
        double ph = PC_TWOPI * (x - p->dx0) / p->dlen;
        slope = 0.5 * p->dh * (PC_TWOPI / p->dlen) * sin(ph);
    } else {
        slope = 0.0;
    }
    *out = slope * d_speed(p, t);
    return PC_OK;
}

/* the front and the rear wheel's road velocity */
static int velf(pc_t *p, double t, double *out)
{
    if (p->road == PC_ROAD_DRIVEN)
        return dvel(p, t, 0.0, out);
    return vel(p, t, out);
}

static int velr(pc_t *p, double t, double *out)
{
    if (p->road == PC_ROAD_DRIVEN)
        return dvel(p, t, p->doff, out);
    return vel(p, t - p->d, out);
}

static long lower_bound(const double *a, long n, double v)   /* bisect_left */
{
    long lo = 0, hi = n;
    while (lo < hi) {
        long mid = lo + (hi - lo) / 2;
        if (a[mid] < v)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

static long upper_bound(const double *a, long n, double v)   /* bisect_right */
{
    long lo = 0, hi = n;
    while (lo < hi) {
        long mid = lo + (hi - lo) / 2;
        if (v < a[mid])
            hi = mid;
        else
            lo = mid + 1;
    }
    return lo;
}

/* ------------------------------------------------------------------ buffers */
static int grow(double **buf, size_t *cap, size_t need, unsigned char **flags)
{
    if (need <= *cap)
        return PC_OK;
    size_t n = *cap ? *cap : 64;
    while (n < need)
        n *= 2;
    double *nb = realloc(*buf, n * sizeof **buf);
    if (!nb)
        return PC_ERR_NOMEM;
    *buf = nb;
    if (flags) {
        unsigned char *nf = realloc(*flags, n);
        if (!nf)
            return PC_ERR_NOMEM;
        *flags = nf;
    }
    *cap = n;
    return PC_OK;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* ------------------------------------------------------------------ commands */
static void apply_arrivals(pc_t *p, double t)
{
    const double eps = 1e-12;
    int n = 0;
    while (n < p->nq && p->q[n].a <= t + eps) {
        const pc_cmd_t *c = &p->q[n];
        if (c->j > p->u_index) {   /* newest wins */
            p->u0 = c->u0;
            p->u1 = c->u1;
            p->u_index = c->j;
            p->bu_valid = 0;
        }
        n++;
    }
    if (n) {
        p->nq -= n;
        memmove(p->q, p->q + n, (size_t)p->nq * sizeof p->q[0]);
    }
}

static double clip(double u, double umax)
{
    return u < -umax ? -umax : (u > umax ? umax : u);
}

static void modal_force(pc_t *p)
{
    double u0 = clip(p->u0, p->umax), u1 = clip(p->u1, p->umax);
    for (int m = 0; m < p->nm; m++)
        p->bu[m] = p->bu0[m] * u0 + p->bu1[m] * u1;
    p->bu_valid = 1;
}

/* The force changed (bu invalid): recompute the modal force and write its jump into du. */
static void force_jump(pc_t *p, double complex *du)
{
    double complex old[PC_MAXM];
    memcpy(old, p->bu, sizeof old);
    modal_force(p);
    for (int m = 0; m < p->nm; m++)
        du[m] = p->bu[m] - old[m];
}

/* ------------------------------------------------------------------ integrator */
static void add_foh(pc_t *p, double complex *F, int *Fp, double s, double h, double dvf, double dvr)
{
    for (int m = 0; m < p->nm; m++) {
        double complex lv = p->lam[m];
        double complex lh = lv * h;
        double complex phi2;
        if (cabs(lh) < 1e-4)
            phi2 = h * (0.5 + lh / 6.0 + (lh * lh) / 24.0);
        else
            phi2 = pquot(pexp(lh) - 1.0 - lh, (lv * lv) * h);
        double complex term = pexp(lv * s) * phi2 * (p->bw0[m] * dvf + p->bw1[m] * dvr);
        F[m] = *Fp ? F[m] + term : term;
    }
    *Fp = 1;
}

/* the jump sum J of an event at ta: J += e^{lambda (t1 - ta)} (bw0 df + bw1 dr [+ du]) */
static void add_jump(pc_t *p, double complex *J, int *Jp, double s, double df, double dr, const double complex *du)
{
    for (int m = 0; m < p->nm; m++) {
        double complex c = du ? p->bw0[m] * df + p->bw1[m] * dr + du[m] : p->bw0[m] * df + p->bw1[m] * dr;
        double complex term = pexp(p->lam[m] * s) * c;
        J[m] = *Jp ? J[m] + term : term;
    }
    *Jp = 1;
}

typedef struct {
    double complex J[PC_MAXM], F[PC_MAXM], g0[PC_MAXM];
    int Jp, Fp;
    double f0, r0, f, r;
} pc_jumps_t;

static int jumps_constant_road(pc_t *p, const double *edges, long ne, double t1, pc_jumps_t *o)
{
    double complex du[PC_MAXM];
    int rc;
    double ta = edges[0];
    if (p->nq && p->q[0].a <= ta + 1e-12)
        apply_arrivals(p, ta);
    if (!p->bu_valid)
        modal_force(p);
    memcpy(o->g0, p->bu, sizeof o->g0);
    double eps = 0.25 * (edges[1] - ta);
    double t = ta + (eps > 1e-9 ? 1e-9 : eps);
    if ((rc = velf(p, t, &o->f0)) || (rc = velr(p, t, &o->r0)))
        return rc;
    double f = o->f0, r = o->r0;
    o->Jp = 0;
    o->Fp = 0;
    for (long i = 1; i < ne - 1; i++) {
        int has_du = 0;
        double fa, ra;
        ta = edges[i];
        if (p->nq && p->q[0].a <= ta + 1e-12) {
            apply_arrivals(p, ta);
            if (!p->bu_valid) {
                force_jump(p, du);
                has_du = 1;
            }
        }
        eps = 0.25 * (edges[i + 1] - ta);
        t = ta + (eps > 1e-9 ? 1e-9 : eps);
        if ((rc = velf(p, t, &fa)) || (rc = velr(p, t, &ra)))
            return rc;
        if (has_du)
            add_jump(p, o->J, &o->Jp, t1 - ta, fa - f, ra - r, du);
        else if (fa != f || ra != r)
            add_jump(p, o->J, &o->Jp, t1 - ta, fa - f, ra - r, NULL);
        f = fa;
        r = ra;
    }
    o->f = f;
    o->r = r;
    return PC_OK;
}

static int jumps_intervals(pc_t *p, const double *edges, const unsigned char *foh, long ne, double t1,
                           pc_jumps_t *o)
{
    double complex du[PC_MAXM];
    int rc;
    double f = 0.0, r = 0.0;
    o->Jp = 0;
    o->Fp = 0;
    o->f0 = o->r0 = 0.0;
    for (long i = 0; i < ne - 1; i++) {
        double ta = edges[i], tb = edges[i + 1];
        double fa, ra;
        int has_du = 0;
        if (p->nq && p->q[0].a <= ta + 1e-12)
            apply_arrivals(p, ta);
        if (!p->bu_valid) {
            force_jump(p, du);
            has_du = 1;
        }
        double h = tb - ta;
        double eps = 0.25 * h;
        if (eps > 1e-9)
            eps = 1e-9;
        if (!foh[i]) {
            double t = ta + eps;
            if ((rc = velf(p, t, &fa)) || (rc = velr(p, t, &ra)))
                return rc;
        } else {
            double fb, rb, sf, sr;
            if ((rc = velf(p, ta + eps, &fa)) || (rc = velr(p, ta + eps, &ra)) || (rc = velf(p, tb - eps, &fb))
                || (rc = velr(p, tb - eps, &rb)))
                return rc;
            if (h > 2 * eps) {
                double den = h - 2 * eps;
                if (1e-30 > den)
                    den = 1e-30;
                sf = (fb - fa) / den;
                sr = (rb - ra) / den;
            } else {
                sf = sr = 0.0;
            }
            double nfa = fa - sf * eps, nra = ra - sr * eps, nfb = fb + sf * eps, nrb = rb + sr * eps;
            fa = nfa;
            ra = nra;
            fb = nfb;
            rb = nrb;
            if (fb != fa || rb != ra)
                add_foh(p, o->F, &o->Fp, t1 - tb, h, fb - fa, rb - ra);
        }
        if (i == 0) {
            o->f0 = fa;
            o->r0 = ra;
            memcpy(o->g0, p->bu, sizeof o->g0);
        } else {
            double df = fa - f, dr = ra - r;
            if (has_du)
                add_jump(p, o->J, &o->Jp, t1 - ta, df, dr, du);
            else if (df != 0.0 || dr != 0.0)
                add_jump(p, o->J, &o->Jp, t1 - ta, df, dr, NULL);
        }
        f = fa;
        r = ra;
    }
    o->f = f;
    o->r = r;
    return PC_OK;
}

static int in_smooth(const pc_t *p, double ta, double tb)
{
    for (int w = 0; w < p->nwin; w++)
        if (ta < p->whi[w] && tb > p->wlo[w])
            return 1;
    return 0;
}

/* _substeps: split the intervals that overlap a smooth window into max_substep sub-steps
 * (np.linspace's values: i * step + ta, the last one tb).  Returns the number of edges or < 0. */
static long substeps(pc_t *p, const double *ev, long nev, int *any)
{
    long ne = 1;
    int rc;
    *any = 0;
    if ((rc = grow(&p->edges, &p->cap_edges, (size_t)nev, &p->foh)))
        return rc;
    p->edges[0] = ev[0];
    for (long i = 0; i + 1 < nev; i++) {
        double ta = ev[i], tb = ev[i + 1];
        if (tb - ta <= 0)
            continue;
        if (in_smooth(p, ta, tb)) {
            double q = ceil((tb - ta) / p->max_substep - 1e-9);
            long n = q < 1.0 ? 1 : (long)q;
            if ((rc = grow(&p->edges, &p->cap_edges, (size_t)(ne + n + (nev - i)), &p->foh)))
                return rc;
            if (n == 1) {
                p->foh[ne - 1] = 1;
                p->edges[ne++] = tb;
            } else {
                double delta = tb - ta;
                double step = delta / (double)n;
                for (long s = 1; s < n; s++) {
                    double y = step == 0.0 ? ((double)s / (double)n) * delta : (double)s * step;
                    p->foh[ne - 1] = 1;
                    p->edges[ne++] = y + ta;
                }
                p->foh[ne - 1] = 1;
                p->edges[ne++] = tb;
            }
            *any = 1;
        } else {
            p->foh[ne - 1] = 0;
            p->edges[ne++] = tb;
        }
    }
    return ne;
}

static void add_clamped(double *ev, long *n, double b, double t0, double t1)
{
    ev[(*n)++] = b < t0 ? t0 : (b > t1 ? t1 : b);
}

static void update_x(pc_t *p)
{
    for (int i = 0; i < PC_NX; i++) {
        double s = 0.0;
        for (int m = 0; m < p->nm; m++) {
            double complex o = p->out[i * p->nm + m];
            s += creal(o) * creal(p->z[m]) - cimag(o) * cimag(p->z[m]);
        }
        p->io[i] = s;
    }
}

static int advance(pc_t *p)
{
    double Ts = p->Ts, d = p->d;
    double t0 = (double)p->k * Ts, t1 = (double)(p->k + 1) * Ts;
    int rc;
    long nev = 0;

    /* events: t0, t1, arrivals in (t0, t1), breakpoints under both wheels (clamped to [t0, t1]) */
    long kf0 = 0, kf1 = 0, kr0 = 0, kr1 = 0;
    if (p->road == PC_ROAD_GRID) {
        kf0 = lower_bound(p->knots, p->nknots, t0);
        kf1 = upper_bound(p->knots, p->nknots, t1);
        kr0 = lower_bound(p->knots, p->nknots, t0 - d);
        kr1 = upper_bound(p->knots, p->nknots, t1 - d);
    } else if (p->road == PC_ROAD_DRIVEN) {   /* each wheel's own breakpoints in [t0, t1] */
        kf0 = lower_bound(p->dbf, p->nbf, t0);
        kf1 = upper_bound(p->dbf, p->nbf, t1);
        kr0 = lower_bound(p->dbr, p->nbr, t0);
        kr1 = upper_bound(p->dbr, p->nbr, t1);
    }
    size_t need = 2 + (size_t)p->nq + (size_t)(kf1 - kf0) + (size_t)(kr1 - kr0) + 4;
    if ((rc = grow(&p->ev, &p->cap_ev, need, NULL)))
        return rc;
    double *ev = p->ev;
    ev[nev++] = t0;
    ev[nev++] = t1;
    for (int i = 0; i < p->nq; i++) {
        double a = p->q[i].a;
        if (a >= t1)
            break;
        if (a > t0)
            ev[nev++] = a;
    }
    if (p->road == PC_ROAD_GRID) {
        for (long kk = kf0; kk < kf1; kk++)
            add_clamped(ev, &nev, p->knots[kk], t0, t1);
        for (long kk = kr0; kk < kr1; kk++)
            add_clamped(ev, &nev, p->knots[kk] + d, t0, t1);
    } else if (p->road == PC_ROAD_DRIVEN) {
        for (long kk = kf0; kk < kf1; kk++)
            add_clamped(ev, &nev, p->dbf[kk], t0, t1);
        for (long kk = kr0; kk < kr1; kk++)
            add_clamped(ev, &nev, p->dbr[kk], t0, t1);
    } else {
        double b[2] = {p->bts, p->bte};
        for (int i = 0; i < 2; i++)
            if (t0 <= b[i] && b[i] <= t1)
                add_clamped(ev, &nev, b[i], t0, t1);
        double r0 = t0 - d, r1 = t1 - d;
        for (int i = 0; i < 2; i++)
            if (r0 <= b[i] && b[i] <= r1)
                add_clamped(ev, &nev, b[i] + d, t0, t1);
    }
    /* sorted(set(ev)) */
    if (nev <= 32) {
        for (long i = 1; i < nev; i++) {
            double v = ev[i];
            long j = i - 1;
            while (j >= 0 && ev[j] > v) {
                ev[j + 1] = ev[j];
                j--;
            }
            ev[j + 1] = v;
        }
    } else {
        qsort(ev, (size_t)nev, sizeof ev[0], cmp_double);
    }
    long nu = 1;
    for (long i = 1; i < nev; i++)
        if (ev[i] != ev[nu - 1])
            ev[nu++] = ev[i];
    nev = nu;

    const double *edges = ev;
    long ne = nev;
    int any_foh = 0;
    if (p->nwin > 0) {
        long n = substeps(p, ev, nev, &any_foh);
        if (n < 0)
            return (int)n;
        edges = p->edges;
        ne = n;
    }
    double h = t1 - t0;
    if (!p->E0_valid || p->E0_h != h) {
        for (int m = 0; m < p->nm; m++)
            p->E0[m] = pexp(p->lam[m] * h);
        p->E0_h = h;
        p->E0_valid = 1;
    }
    pc_jumps_t o;
    if (!any_foh)
        rc = jumps_constant_road(p, edges, ne, t1, &o);
    else
        rc = jumps_intervals(p, edges, p->foh, ne, t1, &o);
    if (rc)
        return rc;
    for (int m = 0; m < p->nm; m++) {
        double complex c0 = p->bw0[m], c1 = p->bw1[m], il = p->minv[m];
        double complex z;
        if (!o.Jp)
            z = p->E0[m] * (p->z[m] + (c0 * o.f0 + c1 * o.r0 + o.g0[m]) * il) - (c0 * o.f + c1 * o.r + p->bu[m]) * il;
        else
            z = p->E0[m] * (p->z[m] + (c0 * o.f0 + c1 * o.r0 + o.g0[m]) * il)
                + (o.J[m] - (c0 * o.f + c1 * o.r + p->bu[m])) * il;
        if (o.Fp)
            z = z + o.F[m];
        p->z[m] = z;
    }
    p->k += 1;
    update_x(p);
    double t = (double)p->k * Ts;
    if (p->nq && p->q[0].a <= t + 1e-12)
        apply_arrivals(p, t);
    return PC_OK;
}

/* ------------------------------------------------------------------ interface */

void plant_core_free(void *h);

/* The driven road's data: road_par = surface (1 grid, 0 bump), rear offset, profile knots np, slopes ns,
 * front and rear breakpoints nbf and nbr, grid start, step, lo - tol, hi + tol, bump x0, x1, height, length;
 * vk = times[np], speeds[np], accelerations[np] (the last unused), positions[np], slopes[ns],
 * front breakpoints[nbf], rear breakpoints[nbr] (both sorted). */
static int driven_setup(pc_t *p, const double *par, long nvk, const double *vk)
{
    long np_ = (long)par[2], ns = (long)par[3], nbf = (long)par[4], nbr = (long)par[5];
    if (np_ < 1 || ns < 0 || nbf < 0 || nbr < 0 || !vk || nvk != 4 * np_ + ns + nbf + nbr || (par[0] != 0.0 && ns < 1))
        return PC_ERR_ARGS;
    double *buf = malloc((size_t)nvk * sizeof *buf);
    if (!buf)
        return PC_ERR_NOMEM;
    memcpy(buf, vk, (size_t)nvk * sizeof *vk);
    p->dnp = np_;
    p->dt = buf;
    p->dv = buf + np_;
    p->da = buf + 2 * np_;
    p->dpos = buf + 3 * np_;
    p->dslope = buf + 4 * np_;
    p->nslope = ns;
    p->dbf = p->dslope + ns;
    p->nbf = nbf;
    p->dbr = p->dbf + nbf;
    p->nbr = nbr;
    p->dgrid = par[0] != 0.0;
    p->doff = par[1];
    p->dxs = par[6];
    p->ddx = par[7];
    p->dlo = par[8];
    p->dhi = par[9];
    p->dx0 = par[10];
    p->dx1 = par[11];
    p->dh = par[12];
    p->dlen = par[13];
    return PC_OK;
}

/* Create a core.  modal: 6 nm complex values (lam, 1/lam, Bt[:, 0..3] of the modes); out: PC_NX x nm
 * complex (row-major); z0: nm complex; scal: Ts, umax, d, max_substep; win: nwin (lo, hi) pairs;
 * road_par: grid: v, x0, dx, lo - tol, hi + tol, number of knots; bump: start, end, amplitude,
 * duration; vk: nvk values (grid); io: the caller's buffer of >= 11 doubles (x, vel, f0, f1), kept. */
void *plant_core_new(int nm, const double complex *modal, const double complex *out, const double complex *z0,
                     const double *scal, int nwin, const double *win, int road, const double *road_par,
                     long nvk, const double *vk, double *io)
{
    if (nm < 1 || nm > PC_MAXM || nwin < 0 || nwin > PC_MAXW || !io
        || (road != PC_ROAD_GRID && road != PC_ROAD_BUMP && road != PC_ROAD_DRIVEN))
        return NULL;
    pc_t *p = calloc(1, sizeof *p);
    if (!p)
        return NULL;
    p->nm = nm;
    for (int m = 0; m < nm; m++) {
        p->lam[m] = modal[m];
        p->minv[m] = modal[nm + m];
        p->bw0[m] = modal[2 * nm + m];
        p->bw1[m] = modal[3 * nm + m];
        p->bu0[m] = modal[4 * nm + m];
        p->bu1[m] = modal[5 * nm + m];
        p->z[m] = z0[m];
        p->bu[m] = 0.0;
    }
    memcpy(p->out, out, (size_t)(PC_NX * nm) * sizeof out[0]);
    p->Ts = scal[0];
    p->umax = scal[1];
    p->d = scal[2];
    p->max_substep = scal[3];
    p->u_index = -1.0;
    p->nwin = nwin;
    for (int w = 0; w < nwin; w++) {
        p->wlo[w] = win[2 * w];
        p->whi[w] = win[2 * w + 1];
    }
    p->road = road;
    if (road == PC_ROAD_GRID) {
        p->gv = road_par[0];
        p->gx0 = road_par[1];
        p->gdx = road_par[2];
        p->glo = road_par[3];
        p->ghi = road_par[4];
        p->nknots = (long)road_par[5];
        if (nvk < 1 || p->nknots != nvk + 1 || !vk) {
            free(p);
            return NULL;
        }
        p->nvk = nvk;
        p->vk = malloc((size_t)nvk * sizeof *p->vk);
        p->knots = malloc((size_t)p->nknots * sizeof *p->knots);
        if (!p->vk || !p->knots) {
            free(p->vk);
            free(p->knots);
            free(p);
            return NULL;
        }
        memcpy(p->vk, vk, (size_t)nvk * sizeof *vk);
        for (long kk = 0; kk < p->nknots; kk++)
            p->knots[kk] = (p->gx0 + p->gdx * (double)kk) / p->gv;
    } else if (road == PC_ROAD_DRIVEN) {
        if (driven_setup(p, road_par, nvk, vk) != PC_OK) {
            plant_core_free(p);
            return NULL;
        }
    } else {
        p->bts = road_par[0];
        p->bte = road_par[1];
        p->bamp = road_par[2];
        p->bT = road_par[3];
    }
    p->io = io;
    update_x(p);
    return p;
}

void plant_core_free(void *h)
{
    pc_t *p = h;
    if (!p)
        return;
    free(p->vk);
    free(p->knots);
    free(p->dt);
    free(p->ev);
    free(p->edges);
    free(p->foh);
    free(p);
}

/* The sample at k Ts: arrivals applied, io = x, dzrf(t), saturated forces.  Returns the saturation
 * flags (bit 0 front, bit 1 rear) or a PC_ERR_* code. */
int plant_core_sample(void *h)
{
    pc_t *p = h;
    double t = (double)p->k * p->Ts;
    if (p->nq && p->q[0].a <= t + 1e-12)
        apply_arrivals(p, t);
    double umax = p->umax, u0 = p->u0, u1 = p->u1;
    double v;
    int rc = velf(p, t, &v);
    if (rc)
        return rc;
    p->io[PC_NX] = v;
    p->io[PC_NX + 1] = clip(u0, umax);
    p->io[PC_NX + 2] = clip(u1, umax);
    return (fabs(u0) > umax ? 1 : 0) | (fabs(u1) > umax ? 2 : 0);
}

/* Register the command issued at sample j (arrival a): inserted after every pending command of key
 * (arrival, j) <= (a, j), as a stable sort of the appended list would place it. */
int plant_core_command(void *h, double a, double j, double u0, double u1)
{
    pc_t *p = h;
    if (p->nq >= PC_QCAP)
        return PC_ERR_QUEUE;
    int i = p->nq;
    while (i > 0 && (p->q[i - 1].a > a || (p->q[i - 1].a == a && p->q[i - 1].j > j)))
        i--;
    memmove(p->q + i + 1, p->q + i, (size_t)(p->nq - i) * sizeof p->q[0]);
    p->q[i].a = a;
    p->q[i].j = j;
    p->q[i].u0 = u0;
    p->q[i].u1 = u1;
    p->nq++;
    return PC_OK;
}

/* Integrate from k Ts to (k + 1) Ts; io = x(t1).  Returns 0 or a PC_ERR_* code. */
int plant_core_advance(void *h)
{
    return advance((pc_t *)h);
}

/* plant_core_command then plant_core_advance (one call per step). */
int plant_core_command_advance(void *h, double a, double j, double u0, double u1)
{
    int rc = plant_core_command(h, a, j, u0, u1);
    return rc ? rc : advance((pc_t *)h);
}

long long plant_core_get_k(void *h)
{
    return ((pc_t *)h)->k;
}

void plant_core_set_k(void *h, long long k)
{
    ((pc_t *)h)->k = k;
}

double plant_core_error_time(void *h)
{
    return ((pc_t *)h)->error_time;
}

int plant_core_queue_capacity(void)
{
    return PC_QCAP;
}

/* Inspection: z (nm complex) into z_out, (u0, u1, u_index) into u_out; returns nm. */
int plant_core_state(void *h, double complex *z_out, double *u_out)
{
    pc_t *p = h;
    for (int m = 0; m < p->nm; m++)
        z_out[m] = p->z[m];
    u_out[0] = p->u0;
    u_out[1] = p->u1;
    u_out[2] = p->u_index;
    return p->nm;
}

/* Inspection: up to cap pending commands as (a, j, u0, u1) rows; returns how many are pending. */
int plant_core_pending(void *h, double *buf, int cap)
{
    pc_t *p = h;
    for (int i = 0; i < p->nq && i < cap; i++) {
        buf[4 * i] = p->q[i].a;
        buf[4 * i + 1] = p->q[i].j;
        buf[4 * i + 2] = p->q[i].u0;
        buf[4 * i + 3] = p->q[i].u1;
    }
    return p->nq;
}
