/* c_explicit: the explicit hybrid MPC of aerial-hil as a C controller process (the unit under test).
 *
 * It speaks the link of controllers/node.py (hil/links/protocol.py): binds its own UDP port on
 * 127.0.0.1, announces itself with HEARTBEATs to the harness (--mavlink udp:HOST:PORT or $HIL_MAVLINK_URL),
 * feeds ATTITUDE_QUATERNION, HIGHRES_IMU, ATT_POS_MOCAP and NAMED_VALUE_FLOAT TAC_FRONT/TAC_BACK into
 * the estimator (controllers/estimator.py, ported: per-axis Kalman filter on position and velocity, the
 * model's forward simulation when the IMU is stale, the contact reset to the surface), takes the
 * reference from SET_POSITION_TARGET_LOCAL_NED and answers every SYSTEM_TIME tick with DEBUG_FLOAT_ARRAY
 * "CTRL" (INTERNAL_FIELDS) and then SET_ATTITUDE_TARGET stamped with the tick.
 *
 * The law is controllers/hybrid/controller.py's HybridOnline.step with the exported tables
 * (explicit_law.h): guard map of Table I, rate-limited force reference, the longitudinal sequence choice,
 * the touch-down, lat/alt along the chosen sequence. Where no region holds the state it applies the
 * mode's saturated LQR law (el_fallback): there is no online solver on board. The dead-time predictor
 * of identified models (tau > 0) is not ported: the shipped model has tau = 0.
 *
 * Config (--config FILE or $HIL_CONFIG, the harness's JSON): surface.x_ned and contact_offset_m.
 */
#define _POSIX_C_SOURCE 200809L
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <common/mavlink.h>

#include "explicit_law.h"

#define PLANT_SYSTEM 1
#define PLANT_COMPONENT 1
#define CONTROLLER_COMPONENT 191
#define THRUST_FULL_SCALE_N (4 * 5.58)
#define CONTACT_FORCE_N 0.05
#define IMU_MAX_AGE_US 20000
#define TACTILE_TIMEOUT_S 0.05
#define FORCE_RATE_N_S 0.5
#define TOUCHDOWN_STEPS 4
#define IDLE_TIMEOUT_S 30.0

/* ------------------------------------------------------------------------------------------------ */
/* estimator (controllers/estimator.py) */

typedef struct {
    double p[3], v[3], P[3][4], q[4], rates[3], thrust, acc[3];
    int have_acc, have_imu, have_t, have_mocap, initialised;
    long long imu_us, t_us, last_mocap_us;
    double touch[2];
    long long touch_t[2];
    int have_touch[2];
    int have_surface;
    double surface_x, contact_offset, qa, rm, lam[3], tactile_timeout_s;
    long rejected;
} estimator;

static int finite(double a) { return a == a && fabs(a) <= 1.7976931348623157e308; }

static void est_init(estimator *e, int have_surface, double surface_x, double offset)
{
    int i;
    memset(e, 0, sizeof *e);
    for (i = 0; i < 3; i++) {
        e->P[i][0] = 1.0;
        e->P[i][3] = 1.0;
    }
    e->q[0] = 1.0;
    e->thrust = el_model.m * el_model.g;
    e->have_surface = have_surface;
    e->surface_x = surface_x;
    e->contact_offset = offset;
    e->qa = 0.3 * 0.3;
    e->rm = 0.001 * 0.001;
    e->lam[0] = el_model.lambda_lon_ff;
    e->lam[1] = el_model.lambda_lat_ff;
    e->lam[2] = el_model.lambda_alt_ff;
    e->tactile_timeout_s = TACTILE_TIMEOUT_S;
}

static int est_contact(const estimator *e)
{
    long long now = e->have_t ? e->t_us : 0;
    int i;
    for (i = 0; i < 2; i++)
        if (e->touch[i] > CONTACT_FORCE_N && e->have_touch[i] && (now - e->touch_t[i]) * 1e-6 <= e->tactile_timeout_s)
            return 1;
    return 0;
}

static double est_tactile_age_s(const estimator *e)
{
    long long newest = 0, now = e->have_t ? e->t_us : 0;
    int i, any = 0;
    double age;
    for (i = 0; i < 2; i++)
        if (e->have_touch[i] && (!any || e->touch_t[i] > newest)) {
            newest = e->touch_t[i];
            any = 1;
        }
    if (!any) return INFINITY;
    age = (now - newest) * 1e-6;
    return age > 0.0 ? age : 0.0;
}

static void est_clamp(estimator *e, int reset)
{
    double wall;
    if (!e->have_surface) return;
    wall = e->surface_x - e->contact_offset;
    if (reset || (est_contact(e) && e->p[0] != wall)) {
        e->p[0] = wall;
        e->v[0] = 0.0;
        e->P[0][0] = 1e-6;
        e->P[0][1] = 0.0;
        e->P[0][2] = 0.0;
        e->P[0][3] = 1e-4;
    } else if (e->p[0] > wall) {
        e->p[0] = wall; /* the pad cannot be inside the wall */
        if (e->v[0] > 0.0) e->v[0] = 0.0;
    }
}

static void est_predict(estimator *e, long long t_us)
{
    double dt, w, x, y, z, r02, r12, r22, ax, ay, az, hdt2, g0g0, g0g1, g1g1;
    int i;
    if (!e->initialised || !e->have_t) {
        e->t_us = t_us;
        e->have_t = 1;
        return;
    }
    dt = (t_us - e->t_us) * 1e-6;
    if (dt <= 0) return;
    e->t_us = t_us;
    w = e->q[0];
    x = e->q[1];
    y = e->q[2];
    z = e->q[3];
    r02 = 2 * (x * z + w * y);
    r12 = 2 * (y * z - w * x);
    r22 = 1 - 2 * (x * x + y * y);
    if (e->have_acc && e->have_imu && t_us - e->imu_us <= IMU_MAX_AGE_US) {
        double r00 = 1 - 2 * (y * y + z * z), r01 = 2 * (x * y - w * z);
        double r10 = 2 * (x * y + w * z), r11 = 1 - 2 * (x * x + z * z);
        double r20 = 2 * (x * z - w * y), r21 = 2 * (y * z + w * x);
        ax = r00 * e->acc[0] + r01 * e->acc[1] + r02 * e->acc[2];
        ay = r10 * e->acc[0] + r11 * e->acc[1] + r12 * e->acc[2];
        az = r20 * e->acc[0] + r21 * e->acc[1] + r22 * e->acc[2] + el_model.g;
    } else {
        double f = -e->thrust / el_model.m;
        ax = r02 * f - e->lam[0] * e->v[0];
        ay = r12 * f - e->lam[1] * e->v[1];
        az = r22 * f + el_model.g - e->lam[2] * e->v[2];
    }
    if (e->have_surface && est_contact(e)) ax = 0.0;
    hdt2 = 0.5 * dt * dt;
    e->p[0] += e->v[0] * dt + 0.5 * ax * dt * dt;
    e->p[1] += e->v[1] * dt + 0.5 * ay * dt * dt;
    e->p[2] += e->v[2] * dt + 0.5 * az * dt * dt;
    e->v[0] += ax * dt;
    e->v[1] += ay * dt;
    e->v[2] += az * dt;
    g0g0 = hdt2 * hdt2 * e->qa;
    g0g1 = hdt2 * dt * e->qa;
    g1g1 = dt * dt * e->qa;
    for (i = 0; i < 3; i++) {
        double P00 = e->P[i][0], P01 = e->P[i][1], P10 = e->P[i][2], P11 = e->P[i][3];
        double a00 = P00 + dt * P10, a01 = P01 + dt * P11;
        e->P[i][0] = a00 + a01 * dt + g0g0;
        e->P[i][1] = a01 + g0g1;
        e->P[i][2] = P10 + P11 * dt + g0g1;
        e->P[i][3] = P11 + g1g1;
    }
    est_clamp(e, 0);
}

static void est_attitude(estimator *e, long long t_us, const float q[4], float p, float qr, float r)
{
    double n;
    if (!(finite(q[0]) && finite(q[1]) && finite(q[2]) && finite(q[3]) && finite(p) && finite(qr) && finite(r))) {
        e->rejected++;
        return;
    }
    n = sqrt((double)q[0] * q[0] + (double)q[1] * q[1] + (double)q[2] * q[2] + (double)q[3] * q[3]);
    if (n < 1e-6) return;
    e->q[0] = q[0] / n;
    e->q[1] = q[1] / n;
    e->q[2] = q[2] / n;
    e->q[3] = q[3] / n;
    e->rates[0] = p;
    e->rates[1] = qr;
    e->rates[2] = r;
    est_predict(e, t_us);
}

static void est_imu(estimator *e, long long t_us, float a0, float a1, float a2)
{
    if (!(finite(a0) && finite(a1) && finite(a2))) {
        e->rejected++;
        return;
    }
    est_predict(e, t_us);
    e->acc[0] = a0;
    e->acc[1] = a1;
    e->acc[2] = a2;
    e->have_acc = 1;
    e->imu_us = t_us;
    e->have_imu = 1;
}

static void est_mocap(estimator *e, long long t_us, float x, float y, float z)
{
    double meas[3];
    int i;
    if (!(finite(x) && finite(y) && finite(z))) {
        e->rejected++;
        return;
    }
    meas[0] = x;
    meas[1] = y;
    meas[2] = z;
    if (!e->initialised) {
        for (i = 0; i < 3; i++) {
            e->p[i] = meas[i];
            e->v[i] = 0.0;
            e->P[i][0] = e->rm;
            e->P[i][1] = 0.0;
            e->P[i][2] = 0.0;
            e->P[i][3] = 0.01;
        }
        e->initialised = 1;
        e->t_us = t_us;
        e->have_t = 1;
    } else {
        est_predict(e, t_us);
        for (i = 0; i < 3; i++) {
            double P00 = e->P[i][0], P01 = e->P[i][1], P10 = e->P[i][2], P11 = e->P[i][3];
            double s = P00 + e->rm, k0 = P00 / s, k1 = P10 / s, innov = meas[i] - e->p[i];
            e->p[i] += k0 * innov;
            e->v[i] += k1 * innov;
            e->P[i][0] = P00 - k0 * P00;
            e->P[i][1] = P01 - k0 * P01;
            e->P[i][2] = P10 - k1 * P00;
            e->P[i][3] = P11 - k1 * P01;
        }
    }
    e->last_mocap_us = t_us;
    e->have_mocap = 1;
    est_clamp(e, 0);
}

static void est_tactile(estimator *e, long long t_us, int pad, float force)
{
    if (!finite(force)) {
        e->rejected++;
        return;
    }
    e->touch[pad] = force;
    e->touch_t[pad] = t_us;
    e->have_touch[pad] = 1;
    if (est_contact(e)) est_clamp(e, 1);
}

/* roll, pitch, yaw (ZYX) of the attitude and the Euler rates of the body rates */
static void est_euler(const estimator *e, double rpy[3], double rates[3])
{
    double w = e->q[0], x = e->q[1], y = e->q[2], z = e->q[3], s, sr, cr, tp, cp;
    rpy[0] = atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y));
    s = 2.0 * (w * y - z * x);
    s = s > 1.0 ? 1.0 : (s < -1.0 ? -1.0 : s);
    rpy[1] = asin(s);
    rpy[2] = atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z));
    sr = sin(rpy[0]);
    cr = cos(rpy[0]);
    tp = tan(rpy[1]);
    cp = cos(rpy[1]);
    rates[0] = e->rates[0] + sr * tp * e->rates[1] + cr * tp * e->rates[2];
    rates[1] = cr * e->rates[1] - sr * e->rates[2];
    rates[2] = (sr * e->rates[1] + cr * e->rates[2]) / cp;
}

/* ------------------------------------------------------------------------------------------------ */
/* the hybrid law with the tables (controllers/hybrid/controller.py, explicit.py) */

enum { FF = 0, PI = 1 };

typedef struct {
    double u0, cost;
    int feasible, in_domain;
    int32_t sequence, region;
} solution;

typedef struct {
    int mode, have_force, have_plan, have_touchdown, touchdown_unsure;
    double xdot_prev, force, u_prev[3];
    long tick, plan_tick, plan_k, touchdown_tick;
    long n_fallback, n_out_of_domain, n_touchdown;
} law;

static const el_table *const TABLE[3][2] = {{&el_lon_ff, &el_lon_pi}, {&el_lat_ff, &el_lat_pi}, {&el_alt_ff, &el_alt_pi}};

/* ExplicitMPC.solve without the online solver: the table, else the mode's saturated LQR law */
static solution solve(law *L, int sub, int mode, const double *x0, const double *v, int32_t sequence)
{
    const el_table *t = TABLE[sub][mode];
    const int n = sub == 2 ? 2 : 4;
    solution s;
    el_result r;
    int32_t part = -1;
    int i, ok = 1;
    for (i = 0; i < n; i++) ok = ok && finite(x0[i]);
    if (sequence >= 0) part = el_partition_of(t, sequence);
    if (ok && (sequence < 0 || part >= 0) && el_evaluate(t, v, part, L->u_prev[sub], &r) == EL_OK) {
        L->u_prev[sub] = r.u0;
        s.u0 = r.u0;
        s.cost = r.cost;
        s.feasible = s.in_domain = 1;
        s.sequence = r.sequence;
        s.region = r.region;
        return s;
    }
    L->n_out_of_domain++;
    s.u0 = el_fallback(&el_fallback_laws[2 * sub + mode], x0, v[t->nv - 2 + mode]);
    s.cost = INFINITY;
    s.feasible = s.in_domain = 0;
    s.sequence = s.region = -1;
    return s;
}

/* mode_sequences(N): 0..N FF^k PI^(N-k) (k FF steps), N+1.. undocking (not of docking form) */
static long ff_steps(int32_t sequence) { return sequence <= el_model.N ? sequence : el_model.N; }

static void rotate_tilt(double theta, double phi, double psi, double *tb, double *pb)
{
    double c = cos(psi), s = sin(psi);
    *tb = c * theta - s * phi;
    *pb = s * theta + c * phi;
}

static int next_mode(int mode, int s, double xdot, double xdot_prev)
{
    const double dx = el_model.dx_min;
    double vp, vm;
    if (!(finite(xdot) && finite(xdot_prev))) return mode;
    vp = fabs(xdot) < dx ? 0.0 : xdot;
    vm = fabs(xdot_prev) < dx ? 0.0 : xdot_prev;
    if (mode == FF) {
        if (vp * vm < 0.0 && fabs(xdot) >= dx) return FF; /* rebound */
        if (s && vp * vm <= 0.0 && fabs(xdot) <= dx) return PI;
        return FF;
    }
    return (!s && fabs(xdot) >= dx) ? FF : PI;
}

typedef struct {
    double x_lon[4], x_lat[4], x_alt[2], psi, yaw_ref;
    double sigma_x; /* 1-sigma of x_lon[0] (m): grows while mocap is lost; 0 without a surface */
    int contact, tactile_fresh;
    el_reference ref;
} law_input;

typedef struct {
    double roll, pitch, yaw, thrust;
    solution lon, lat, alt;
    int touchdown;
} law_output;

/* HybridOnline._touchdown_phase: the touch-down begins when the docking plan touches within
 * TOUCHDOWN_STEPS samples, or, approaching through a blackout, when the estimated gap is within the
 * estimate's 1-sigma (sigma_x) and that exceeds those samples' travel (issue 18 item 17) */
static int touchdown_phase(law *L, int mode, const solution *s_lon, const double *x_lon, int fresh, double sigma_x)
{
    const long N = el_model.N;
    int unsure, expired;
    double travel;
    if (mode == PI || !fresh || !(finite(x_lon[0]) && finite(x_lon[1]) && finite(x_lon[2]) && finite(x_lon[3]))) {
        L->have_touchdown = L->have_plan = 0;
        return 0;
    }
    unsure = sigma_x > 0.0 && -x_lon[0] <= sigma_x; /* the surface may be here already */
    /* no contact within a horizon: plan afresh, but not while a touch-down begun on the uncertainty is
       still within it */
    expired = L->have_touchdown && L->tick - L->touchdown_tick >= N;
    if (expired && !(L->touchdown_unsure && unsure)) L->have_touchdown = 0;
    if (s_lon->feasible) {
        long k = ff_steps(s_lon->sequence);
        L->have_plan = 1 <= k && k < N;
        L->plan_tick = L->tick;
        L->plan_k = k;
    }
    if (!L->have_touchdown && L->have_plan && L->tick - L->plan_tick < N &&
        L->plan_k - (L->tick - L->plan_tick) <= TOUCHDOWN_STEPS) {
        L->have_touchdown = 1;
        L->touchdown_tick = L->tick;
    }
    travel = x_lon[1] * TOUCHDOWN_STEPS * el_model.Ts;
    if (!L->have_touchdown) {
        L->touchdown_unsure = 0.0 < travel && travel < sigma_x && unsure;
        if (L->touchdown_unsure) {
            L->have_touchdown = 1;
            L->touchdown_tick = L->tick;
        }
    }
    return L->have_touchdown;
}

static law_output law_step(law *L, const law_input *in)
{
    law_output o;
    double x_lon[4], x_lat[4], x_alt[2], v[EL_NV_MAX], xdot, th_est, ph_est, tilt, psi;
    el_reference ref = in->ref;
    int mode;
    int32_t seq;
    L->tick++;
    psi = finite(in->psi) ? in->psi : 0.0;
    memcpy(x_lon, in->x_lon, sizeof x_lon);
    memcpy(x_lat, in->x_lat, sizeof x_lat);
    memcpy(x_alt, in->x_alt, sizeof x_alt);
    rotate_tilt(in->x_lon[2], in->x_lat[2], -psi, &x_lon[2], &x_lat[2]);
    rotate_tilt(in->x_lon[3], in->x_lat[3], -psi, &x_lon[3], &x_lat[3]);
    xdot = x_lon[1];
    L->mode = next_mode(L->mode, in->contact, xdot, L->xdot_prev);
    if (L->mode == PI && !in->tactile_fresh) L->mode = FF; /* contact unknown: plan as free flight */
    if (finite(xdot)) L->xdot_prev = xdot;
    mode = L->mode;
    if (mode == PI) {
        x_lon[0] = x_lon[1] = 0.0;
    } else if (finite(x_lon[0]) && x_lon[0] > 0.0) {
        x_lon[0] = 0.0;
    }
    if (ref.has_force && finite(ref.force)) { /* _limit_force */
        double step = FORCE_RATE_N_S * el_model.Ts, d;
        if (!L->have_force) {
            L->force = ref.force;
            L->have_force = 1;
        }
        d = ref.force - L->force;
        L->force += d < -step ? -step : (d > step ? step : d);
        ref.force = L->force;
    }
    el_lon_parameters(&ref, x_lon, v);
    o.lon = solve(L, 0, mode, x_lon, v, -1);
    seq = o.lon.feasible ? o.lon.sequence : -1;
    o.touchdown = touchdown_phase(L, mode, &o.lon, x_lon, in->tactile_fresh, finite(in->sigma_x) ? in->sigma_x : 0.0);
    if (o.touchdown) {
        double x_pin[4];
        L->n_touchdown++;
        memcpy(x_pin, x_lon, sizeof x_pin);
        x_pin[0] = x_pin[1] = 0.0;
        el_lon_parameters(&ref, x_pin, v);
        o.lon = solve(L, 0, PI, x_pin, v, 0); /* PI^N: stay in contact */
        seq = -1;
    }
    el_lat_parameters(&ref, x_lat, v);
    o.lat = solve(L, 1, mode, x_lat, v, seq);
    if (!o.lat.feasible && seq >= 0) o.lat = solve(L, 1, mode, x_lat, v, -1);
    el_alt_parameters(&ref, x_alt, v);
    o.alt = solve(L, 2, mode, x_alt, v, seq);
    if (!o.alt.feasible && seq >= 0) o.alt = solve(L, 2, mode, x_alt, v, -1);
    if (!(o.lon.feasible && o.lat.feasible && o.alt.feasible)) L->n_fallback++;
    rotate_tilt(o.lon.u0, o.lat.u0, psi, &o.pitch, &o.roll);
    th_est = finite(in->x_lon[2]) ? in->x_lon[2] : 0.0;
    ph_est = finite(in->x_lat[2]) ? in->x_lat[2] : 0.0;
    tilt = cos(th_est) * cos(ph_est);
    if (tilt < 0.5) tilt = 0.5; /* cos(45 deg)^2 */
    o.thrust = (el_model.m * el_model.g + o.alt.u0) / tilt;
    o.yaw = finite(in->yaw_ref) ? in->yaw_ref : psi;
    return o;
}

/* ------------------------------------------------------------------------------------------------ */
/* the link (controllers/node.py) */

static volatile sig_atomic_t stop_flag = 0;
static void on_signal(int s)
{
    (void)s;
    stop_flag = 1;
}

static double monotonic_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

typedef struct {
    int fd;
    struct sockaddr_in remote;
    uint8_t out[8192];
    size_t n_out;
} link_t;

static void link_queue(link_t *k, const mavlink_message_t *m)
{
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint16_t len = mavlink_msg_to_send_buffer(buf, m);
    if (k->n_out + len > sizeof k->out) {
        sendto(k->fd, k->out, k->n_out, 0, (struct sockaddr *)&k->remote, sizeof k->remote);
        k->n_out = 0;
    }
    memcpy(k->out + k->n_out, buf, len);
    k->n_out += len;
}

static void link_flush(link_t *k)
{
    if (k->n_out) sendto(k->fd, k->out, k->n_out, 0, (struct sockaddr *)&k->remote, sizeof k->remote);
    k->n_out = 0;
}

static void heartbeat(link_t *k)
{
    mavlink_message_t m;
    mavlink_msg_heartbeat_pack(PLANT_SYSTEM, CONTROLLER_COMPONENT, &m, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                               0, 0, MAV_STATE_ACTIVE);
    link_queue(k, &m);
}

/* the JSON number after "key": in text (the harness's config), or fallback */
static double json_number(const char *text, const char *key, double fallback, int *found)
{
    char pat[64];
    const char *p;
    char *end;
    double v;
    snprintf(pat, sizeof pat, "\"%s\"", key);
    p = strstr(text, pat);
    if (found) *found = 0;
    if (!p) return fallback;
    p = strchr(p + strlen(pat), ':');
    if (!p) return fallback;
    v = strtod(p + 1, &end);
    if (end == p + 1) return fallback;
    if (found) *found = 1;
    return v;
}

typedef struct {
    estimator est;
    law law;
    link_t link;
    el_reference ref;
    double yaw_ref;
    int have_ref;
    long rejected, rx_bad;
} node;

static void tick(node *nd, long long t_us)
{
    estimator *e = &nd->est;
    law_input in;
    law_output o;
    double rpy[3], rates[3], t0, solve_us, x, q[4], cr, sr, cp, sp, cy, sy, thrust;
    float data[58], qf[4];
    mavlink_message_t m;
    int i, have_xs = e->have_surface;
    est_predict(e, t_us);
    est_euler(e, rpy, rates);
    x = have_xs ? e->p[0] + e->contact_offset - e->surface_x : e->p[0];
    memset(&in, 0, sizeof in);
    if (nd->have_ref) {
        in.ref = nd->ref;
        in.yaw_ref = nd->yaw_ref;
    } else {
        in.ref.x = x;
        in.ref.y = e->p[1];
        in.ref.z = e->p[2];
        in.yaw_ref = rpy[2];
    }
    in.x_lon[0] = x;
    in.x_lon[1] = e->v[0];
    in.x_lon[2] = rpy[1];
    in.x_lon[3] = rates[1];
    in.x_lat[0] = e->p[1];
    in.x_lat[1] = e->v[1];
    in.x_lat[2] = rpy[0];
    in.x_lat[3] = rates[0];
    in.x_alt[0] = e->p[2];
    in.x_alt[1] = e->v[2];
    in.psi = rpy[2];
    in.contact = est_contact(e);
    in.tactile_fresh = est_tactile_age_s(e) <= e->tactile_timeout_s;
    { /* the estimator's sigma_pos (largest axis), as controllers/runtime.py passes it */
        const double P0 = e->P[0][0] > e->P[1][0] ? (e->P[0][0] > e->P[2][0] ? e->P[0][0] : e->P[2][0])
                                                  : (e->P[1][0] > e->P[2][0] ? e->P[1][0] : e->P[2][0]);
        in.sigma_x = have_xs ? sqrt(P0) : 0.0;
    }
    t0 = monotonic_s();
    o = law_step(&nd->law, &in);
    solve_us = (monotonic_s() - t0) * 1e6;
    if (finite(o.thrust)) e->thrust = o.thrust;
    {
        const double P0 = e->P[0][0] > e->P[1][0] ? (e->P[0][0] > e->P[2][0] ? e->P[0][0] : e->P[2][0])
                                                  : (e->P[1][0] > e->P[2][0] ? e->P[1][0] : e->P[2][0]);
        const double mode = nd->law.mode == PI ? 1.0 : 0.0;
        const double age = e->have_mocap ? (e->t_us - e->last_mocap_us) * 1e-6 : -1.0;
        const double tac_age = est_tactile_age_s(e);
        const double vals[32] = {mode, mode, mode, o.lon.cost + o.lat.cost + o.alt.cost, solve_us, e->p[0], e->p[1],
                                 e->p[2], e->v[0], e->v[1], e->v[2], sqrt(P0),
                                 (o.lon.feasible && o.lat.feasible && o.alt.feasible) ? 1.0 : 0.0,
                                 (o.lon.in_domain && o.lat.in_domain && o.alt.in_domain) ? 0.0 : 1.0, (double)o.lon.region,
                                 (double)o.lon.sequence, age, x, -el_model.m * el_model.g * (finite(in.x_lon[2]) ? in.x_lon[2] : 0.0),
                                 (double)(nd->rejected + e->rejected + nd->rx_bad), tac_age < 1e6 ? tac_age : 1e6,
                                 e->touch[0], e->touch[1], in.contact ? 1.0 : 0.0,
                                 nd->have_ref && nd->ref.has_force ? nd->ref.force : NAN, o.touchdown ? 1.0 : 0.0,
                                 o.lon.cost, o.lat.cost, o.alt.cost, o.lon.feasible, o.lat.feasible, o.alt.feasible};
        for (i = 0; i < 58; i++) data[i] = i < 32 ? (float)vals[i] : 0.0f;
    }
    if (t_us % 1000000 == 0) heartbeat(&nd->link);
    mavlink_msg_debug_float_array_pack(PLANT_SYSTEM, CONTROLLER_COMPONENT, &m, (uint64_t)t_us, "CTRL", 0, data);
    link_queue(&nd->link, &m);
    cr = cos(o.roll / 2);
    sr = sin(o.roll / 2);
    cp = cos(o.pitch / 2);
    sp = sin(o.pitch / 2);
    cy = cos(o.yaw / 2);
    sy = sin(o.yaw / 2);
    q[0] = cr * cp * cy + sr * sp * sy;
    q[1] = sr * cp * cy - cr * sp * sy;
    q[2] = cr * sp * cy + sr * cp * sy;
    q[3] = cr * cp * sy - sr * sp * cy;
    for (i = 0; i < 4; i++) qf[i] = (float)q[i];
    thrust = o.thrust / THRUST_FULL_SCALE_N;
    thrust = thrust > 1.0 ? 1.0 : (thrust < 0.0 ? 0.0 : thrust);
    mavlink_msg_set_attitude_target_pack(PLANT_SYSTEM, CONTROLLER_COMPONENT, &m, (uint32_t)(t_us / 1000), PLANT_SYSTEM,
                                         PLANT_COMPONENT,
                                         ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE |
                                             ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE |
                                             ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                                         qf, 0.0f, 0.0f, 0.0f, (float)thrust);
    link_queue(&nd->link, &m);
    link_flush(&nd->link);
}

static void handle(node *nd, const mavlink_message_t *m)
{
    estimator *e = &nd->est;
    switch (m->msgid) {
    case MAVLINK_MSG_ID_ATTITUDE_QUATERNION: {
        mavlink_attitude_quaternion_t a;
        float q[4];
        mavlink_msg_attitude_quaternion_decode(m, &a);
        q[0] = a.q1;
        q[1] = a.q2;
        q[2] = a.q3;
        q[3] = a.q4;
        est_attitude(e, (long long)a.time_boot_ms * 1000, q, a.rollspeed, a.pitchspeed, a.yawspeed);
        break;
    }
    case MAVLINK_MSG_ID_HIGHRES_IMU: {
        mavlink_highres_imu_t a;
        mavlink_msg_highres_imu_decode(m, &a);
        est_imu(e, (long long)a.time_usec, a.xacc, a.yacc, a.zacc);
        break;
    }
    case MAVLINK_MSG_ID_ATT_POS_MOCAP: {
        mavlink_att_pos_mocap_t a;
        mavlink_msg_att_pos_mocap_decode(m, &a);
        est_mocap(e, (long long)a.time_usec, a.x, a.y, a.z);
        break;
    }
    case MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: {
        mavlink_named_value_float_t a;
        char name[11];
        mavlink_msg_named_value_float_decode(m, &a);
        memcpy(name, a.name, 10);
        name[10] = 0;
        if (strcmp(name, "TAC_FRONT") == 0) est_tactile(e, (long long)a.time_boot_ms * 1000, 0, a.value);
        if (strcmp(name, "TAC_BACK") == 0) est_tactile(e, (long long)a.time_boot_ms * 1000, 1, a.value);
        break;
    }
    case MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: {
        mavlink_set_position_target_local_ned_t a;
        mavlink_msg_set_position_target_local_ned_decode(m, &a);
        if (!(finite(a.x) && finite(a.y) && finite(a.z) && finite(a.vx) && finite(a.vy) && finite(a.vz) &&
              finite(a.yaw))) {
            nd->rejected++;
            break;
        }
        nd->ref.x = e->have_surface ? a.x + e->contact_offset - e->surface_x : a.x;
        nd->ref.y = a.y;
        nd->ref.z = a.z;
        nd->ref.vx = a.vx;
        nd->ref.vy = a.vy;
        nd->ref.vz = a.vz;
        nd->ref.has_force = (a.type_mask & POSITION_TARGET_TYPEMASK_FORCE_SET) && finite(a.afx);
        nd->ref.force = nd->ref.has_force ? a.afx : 0.0;
        nd->yaw_ref = a.yaw;
        nd->have_ref = 1;
        break;
    }
    case MAVLINK_MSG_ID_SYSTEM_TIME: {
        mavlink_system_time_t a;
        mavlink_msg_system_time_decode(m, &a);
        tick(nd, (long long)a.time_boot_ms * 1000);
        break;
    }
    default:
        break;
    }
}

static int parse_url(const char *url, struct sockaddr_in *out)
{
    const char *rest, *colon;
    char host[64];
    long port;
    char *end;
    if (strncmp(url, "udp:", 4) == 0)
        rest = url + 4;
    else if (strncmp(url, "udpout:", 7) == 0)
        rest = url + 7;
    else
        return -1;
    colon = strrchr(rest, ':');
    if (!colon || (size_t)(colon - rest) >= sizeof host || colon == rest) return -1;
    memcpy(host, rest, (size_t)(colon - rest));
    host[colon - rest] = 0;
    port = strtol(colon + 1, &end, 10);
    if (*end || port <= 0 || port > 65535) return -1;
    memset(out, 0, sizeof *out);
    out->sin_family = AF_INET;
    out->sin_port = htons((uint16_t)port);
    return inet_pton(AF_INET, host, &out->sin_addr) == 1 ? 0 : -1;
}

static node ND; /* one node per process: too big for the stack of small targets */

int main(int argc, char **argv)
{
    const char *url = getenv("HIL_MAVLINK_URL"), *cfg = getenv("HIL_CONFIG");
    struct sockaddr_in local;
    socklen_t len = sizeof local;
    double last_rx, last_hb = 0.0, surface_x = 0.0, offset = 0.312;
    int i, have_surface = 0, connected = 0;
    mavlink_status_t status;
    mavlink_message_t msg;
    uint8_t last_drop = 0;
    for (i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--mavlink") == 0 && i + 1 < argc)
            url = argv[++i];
        else if (strcmp(argv[i], "--config") == 0 && i + 1 < argc)
            cfg = argv[++i];
        else {
            fprintf(stderr, "c_explicit: unknown argument %s (expected --mavlink udp:HOST:PORT [--config FILE])\n", argv[i]);
            return 2;
        }
    }
    if (!url || parse_url(url, &ND.link.remote) != 0) {
        fprintf(stderr, "c_explicit: --mavlink %s: expected udp:HOST:PORT\n", url ? url : "(missing)");
        return 2;
    }
    for (i = 0; i < 6; i++) {
        const el_table *t = TABLE[i / 2][i % 2];
        if (el_check(t) != 0) {
            fprintf(stderr, "c_explicit: table %s does not read back (byte order or float format)\n", t->name);
            return 2;
        }
    }
    if (cfg) {
        FILE *f = fopen(cfg, "rb");
        static char text[1 << 16];
        size_t n;
        const char *s;
        if (!f) {
            fprintf(stderr, "c_explicit: --config %s: %s\n", cfg, strerror(errno));
            return 2;
        }
        n = fread(text, 1, sizeof text - 1, f);
        fclose(f);
        text[n] = 0;
        s = strstr(text, "\"surface\"");
        s = s ? strchr(s, ':') : NULL;
        if (s && strncmp(s + 1 + strspn(s + 1, " "), "null", 4) != 0) surface_x = json_number(s, "x_ned", 0.0, &have_surface);
        offset = json_number(text, "contact_offset_m", 0.312, NULL);
    }
    est_init(&ND.est, have_surface, surface_x, offset);
    memset(&ND.law, 0, sizeof ND.law);
    ND.link.fd = socket(AF_INET, SOCK_DGRAM, 0);
    memset(&local, 0, sizeof local);
    local.sin_family = AF_INET;
    local.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (ND.link.fd < 0 || bind(ND.link.fd, (struct sockaddr *)&local, sizeof local) != 0 ||
        getsockname(ND.link.fd, (struct sockaddr *)&local, &len) != 0) {
        fprintf(stderr, "c_explicit: cannot bind udp 127.0.0.1:0: %s\n", strerror(errno));
        return 1;
    }
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    fprintf(stderr, "c_explicit: controller on udp:127.0.0.1:%d -> %s (surface %s %.3f m, offset %.3f m)\n",
            ntohs(local.sin_port), url, have_surface ? "x_ned" : "none", surface_x, offset);
    memset(&status, 0, sizeof status);
    last_rx = monotonic_s();
    while (!stop_flag) {
        double now = monotonic_s();
        fd_set rd;
        struct timeval tv = {0, 100000};
        if (!connected && now - last_hb > 0.5) {
            heartbeat(&ND.link);
            link_flush(&ND.link);
            last_hb = now;
        }
        FD_ZERO(&rd);
        FD_SET(ND.link.fd, &rd);
        if (select(ND.link.fd + 1, &rd, NULL, NULL, &tv) > 0) {
            uint8_t buf[65536];
            ssize_t n = recv(ND.link.fd, buf, sizeof buf, 0), j;
            last_rx = now;
            for (j = 0; j < n; j++)
                if (mavlink_parse_char(MAVLINK_COMM_0, buf[j], &msg, &status)) {
                    connected = 1;
                    handle(&ND, &msg);
                }
            if (status.packet_rx_drop_count != last_drop) {
                ND.rx_bad += (uint8_t)(status.packet_rx_drop_count - last_drop);
                last_drop = status.packet_rx_drop_count;
            }
        } else if (now - last_rx > IDLE_TIMEOUT_S) {
            fprintf(stderr, "c_explicit: no frame from the harness for %.0f s; exiting\n", IDLE_TIMEOUT_S);
            break;
        }
    }
    fprintf(stderr, "c_explicit: exit after %ld ticks (%ld out of domain, %ld touch-down ticks, %ld bad frames)\n",
            ND.law.tick, ND.law.n_out_of_domain, ND.law.n_touchdown, ND.rx_bad);
    return 0;
}
