/*
 * c_pd: the PD law of examples/pymavlink_pd as a C controller for aerial-hil.
 *
 * Speaks the contract (docs/controller-contract.md) with the MAVLink 2 C headers that pymavlink's own
 * generator (mavgen) writes from the common dialect. Build and run:
 *
 *   python -m hil.links.cbuild -o build/c_pd examples/c_pd/c_pd.c -- -O2 -lm
 *   hil run scenarios/hover.yaml --controller build/c_pd
 *
 * The plant's URL (udp:127.0.0.1:PORT) and the config file come in $HIL_MAVLINK_URL and $HIL_CONFIG.
 * Frames: NED world (north towards the wall), FRD body; SI units.
 */
#define _DEFAULT_SOURCE
#include <arpa/inet.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "common/mavlink.h"

#define MASS_KG 0.65
#define G 9.81
#define THRUST_FULL_SCALE_N (4 * 5.58)
#define PUSH_N 0.5
#define MAX_TILT 0.35
#define IGNORE_RATES 7

static volatile sig_atomic_t stop_flag = 0;
static void on_term(int sig) { (void)sig; stop_flag = 1; }

static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* A number after "key": in the config JSON; returns def when absent or null. */
static double json_number(const char *text, const char *key, double def, int *found)
{
    const char *p = strstr(text, key);
    *found = 0;
    if (!p) return def;
    p = strchr(p + strlen(key), ':');
    if (!p) return def;
    char *end;
    double v = strtod(p + 1, &end);
    if (end == p + 1) return def;
    *found = 1;
    return v;
}

struct law {
    int has_wall, have_pos, have_vel, have_ref, force_set;
    double wall, pos[3], vel[3], ref_pos[3], ref_vel[3], ref_yaw, force, yaw, touch;
    uint64_t t_pos;
};

static void on_mocap(struct law *l, uint64_t t_us, const float *p)
{
    for (int i = 0; i < 3; i++)
        if (!isfinite(p[i]) || fabs(p[i]) > 1e4) return; /* reject, carry on */
    if (l->have_pos && t_us > l->t_pos) {
        double dt = (t_us - l->t_pos) * 1e-6;
        for (int i = 0; i < 3; i++) {
            double raw = (p[i] - l->pos[i]) / dt;
            l->vel[i] = dt < 0.5 ? (l->have_vel ? 0.7 * l->vel[i] + 0.3 * raw : raw) : 0.0;
        }
        l->have_vel = 1;
    }
    for (int i = 0; i < 3; i++) l->pos[i] = p[i];
    l->t_pos = t_us;
    l->have_pos = 1;
}

static void step(const struct law *l, double out[4])
{
    static const double kp[3] = {1.2, 1.2, 2.0}, kv[3] = {2.2, 2.2, 3.0}, vmax[3] = {0.5, 0.5, 0.6};
    double acc[3];
    if (!l->have_pos) {
        out[0] = out[1] = 0.0; out[2] = l->yaw; out[3] = MASS_KG * G;
        return;
    }
    for (int i = 0; i < 3; i++) {
        double p_ref = l->have_ref ? l->ref_pos[i] : l->pos[i], v_ref = l->have_ref ? l->ref_vel[i] : 0.0;
        double v_des = clip(v_ref + kp[i] * (p_ref - l->pos[i]), -vmax[i], vmax[i]);
        if (i == 0 && l->has_wall) /* touch at about 0.1 m/s */
            v_des = fmin(v_des, 0.1 + 0.8 * fmax(0.0, l->wall - l->pos[0]));
        acc[i] = kv[i] * (v_des - (l->have_vel ? l->vel[i] : 0.0));
    }
    int pressing = l->touch > 0.05 ||
                   (l->has_wall && l->have_ref && l->wall - l->pos[0] < 0.02 && l->ref_pos[0] > l->wall);
    if (pressing) acc[0] = (l->force_set ? l->force : PUSH_N) / MASS_KG; /* hold the force pitch */
    double pitch_w = clip(-atan2(acc[0], G), -MAX_TILT, MAX_TILT);
    double roll_w = clip(atan2(acc[1], G), -MAX_TILT, MAX_TILT);
    double c = cos(l->yaw), s = sin(l->yaw);
    double roll = s * pitch_w + c * roll_w, pitch = c * pitch_w - s * roll_w;
    out[0] = roll;
    out[1] = pitch;
    out[2] = l->have_ref ? l->ref_yaw : l->yaw;
    out[3] = MASS_KG * (G - acc[2]) / fmax(0.5, cos(roll) * cos(pitch));
}

static void send_msg(int fd, const struct sockaddr_in *to, const mavlink_message_t *m)
{
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint16_t n = mavlink_msg_to_send_buffer(buf, m);
    sendto(fd, buf, n, 0, (const struct sockaddr *)to, sizeof *to);
}

static void heartbeat(int fd, const struct sockaddr_in *to)
{
    mavlink_message_t m;
    mavlink_msg_heartbeat_pack(1, 191, &m, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                               MAV_STATE_ACTIVE);
    send_msg(fd, to, &m);
}

static void answer(int fd, const struct sockaddr_in *to, uint32_t t_ms, const double o[4])
{
    double cr = cos(o[0] / 2), sr = sin(o[0] / 2), cp = cos(o[1] / 2), sp = sin(o[1] / 2);
    double cy = cos(o[2] / 2), sy = sin(o[2] / 2);
    float q[4] = {(float)(cr * cp * cy + sr * sp * sy), (float)(sr * cp * cy - cr * sp * sy),
                  (float)(cr * sp * cy + sr * cp * sy), (float)(cr * cp * sy - sr * sp * cy)};
    float thrust = (float)clip(o[3] / THRUST_FULL_SCALE_N, 0.0, 1.0);
    mavlink_message_t m;
    mavlink_msg_set_attitude_target_pack(1, 191, &m, t_ms, 1, 1, IGNORE_RATES, q, 0.0f, 0.0f, 0.0f, thrust);
    send_msg(fd, to, &m);
}

static void handle(struct law *l, const mavlink_message_t *m, int fd, const struct sockaddr_in *to)
{
    switch (m->msgid) {
    case MAVLINK_MSG_ID_ATT_POS_MOCAP: {
        mavlink_att_pos_mocap_t a;
        mavlink_msg_att_pos_mocap_decode(m, &a);
        float p[3] = {a.x, a.y, a.z};
        on_mocap(l, a.time_usec, p);
        break;
    }
    case MAVLINK_MSG_ID_ATTITUDE_QUATERNION: {
        mavlink_attitude_quaternion_t a;
        mavlink_msg_attitude_quaternion_decode(m, &a);
        if (isfinite(a.q1) && isfinite(a.q2) && isfinite(a.q3) && isfinite(a.q4))
            l->yaw = atan2(2 * (a.q1 * a.q4 + a.q2 * a.q3), 1 - 2 * (a.q3 * a.q3 + a.q4 * a.q4));
        break;
    }
    case MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: {
        mavlink_named_value_float_t a;
        mavlink_msg_named_value_float_decode(m, &a);
        if (strncmp(a.name, "TAC_FRONT", sizeof a.name) == 0 && isfinite(a.value)) l->touch = a.value;
        break;
    }
    case MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: {
        mavlink_set_position_target_local_ned_t a;
        mavlink_msg_set_position_target_local_ned_decode(m, &a);
        float v[7] = {a.x, a.y, a.z, a.vx, a.vy, a.vz, a.yaw};
        for (int i = 0; i < 7; i++)
            if (!isfinite(v[i])) return;
        for (int i = 0; i < 3; i++) {
            l->ref_pos[i] = v[i];
            l->ref_vel[i] = v[3 + i];
        }
        l->ref_yaw = a.yaw;
        l->force_set = (a.type_mask & POSITION_TARGET_TYPEMASK_FORCE_SET) && isfinite(a.afx);
        l->force = a.afx;
        l->have_ref = 1;
        break;
    }
    case MAVLINK_MSG_ID_SYSTEM_TIME: { /* a tick: answer it now, with its own stamp */
        uint32_t t_ms = mavlink_msg_system_time_get_time_boot_ms(m);
        double o[4];
        step(l, o);
        if (t_ms % 1000 == 0) heartbeat(fd, to);
        answer(fd, to, t_ms, o);
        break;
    }
    default:
        break;
    }
}

int main(void)
{
    prctl(PR_SET_PDEATHSIG, SIGTERM); /* the harness gone, even SIGKILLed: exit */
    pid_t parent = getppid();
    const char *url = getenv("HIL_MAVLINK_URL"), *cfg_path = getenv("HIL_CONFIG");
    char host[64];
    int port;
    const char *rest = url ? strchr(url, ':') : NULL; /* udp:HOST:PORT (or udpout:) */
    if (!rest || sscanf(rest + 1, "%63[^:]:%d", host, &port) != 2) {
        fprintf(stderr, "c_pd: $HIL_MAVLINK_URL %s: expected udp:HOST:PORT\n", url ? url : "(unset)");
        return 2;
    }
    struct law l;
    memset(&l, 0, sizeof l);
    char text[65536] = {0};
    FILE *f = cfg_path ? fopen(cfg_path, "r") : NULL;
    if (f) {
        size_t n = fread(text, 1, sizeof text - 1, f);
        text[n] = 0;
        fclose(f);
    }
    int found_x, found_off;
    double sx = json_number(text, "\"x_ned\"", 0.0, &found_x);
    double off = json_number(text, "\"contact_offset_m\"", 0.312, &found_off);
    l.has_wall = found_x;
    l.wall = sx - off; /* CoG north at which the front pad touches */

    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in me = {0}, plant = {0};
    me.sin_family = AF_INET;
    me.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    me.sin_port = 0; /* our own free port; the plant learns it from the first HEARTBEAT */
    bind(fd, (struct sockaddr *)&me, sizeof me);
    plant.sin_family = AF_INET;
    plant.sin_port = htons((uint16_t)port);
    inet_pton(AF_INET, host, &plant.sin_addr);
    signal(SIGTERM, on_term);
    signal(SIGINT, on_term);

    int connected = 0;
    double last_hb = 0.0, last_rx = now_s();
    mavlink_status_t status;
    mavlink_message_t msg;
    memset(&status, 0, sizeof status);
    while (!stop_flag && getppid() == parent && now_s() - last_rx < 30.0) {
        if (!connected && now_s() - last_hb > 0.5) {
            heartbeat(fd, &plant);
            last_hb = now_s();
        }
        fd_set rd;
        FD_ZERO(&rd);
        FD_SET(fd, &rd);
        struct timeval tv = {0, 100000};
        if (select(fd + 1, &rd, NULL, NULL, &tv) <= 0) continue;
        uint8_t buf[65536];
        ssize_t n = recv(fd, buf, sizeof buf, 0);
        /* a frame never spans datagrams: a truncated one must not swallow the start of the next datagram */
        mavlink_reset_channel_status(MAVLINK_COMM_0);
        for (ssize_t i = 0; i < n; i++) { /* several frames may share a datagram; garbage is skipped */
            if (mavlink_parse_char(MAVLINK_COMM_0, buf[i], &msg, &status)) {
                connected = 1;
                last_rx = now_s();
                handle(&l, &msg, fd, &plant);
            }
        }
    }
    close(fd);
    return 0;
}
