/* paper_plant.c: a tdyn bridge in C over the C ABI (bridge-c/include/tdyn_bridge.h).
 *
 * The plant is the paper's planar two-link arm pressing on its stiff stepped surface
 * (SPEC section 2; the values of deploy/scenarios/paper.toml's [plant] table), integrated
 * with RK4 at 10 kHz, written from the equations alone: it shows that a bridge in another
 * language faces the unmodified controller exactly as plant-sim does.
 *
 * Each period: read the arm, tdyn_bridge_publish, tdyn_bridge_wait_torque, apply the
 * command for one period (the brakes, or the torque). The endpoint owns everything else:
 * the claim, the bound controller, the plant's own limits, hold and safe torque, stamps.
 *
 * Build (see tests/tests/c_bridge.rs):
 *   cc -O2 -Ibridge-c/include bridges/c/paper_plant.c -Ltarget/release -ltdyn_bridge_c -lm
 * Run:
 *   paper_plant [--prefix P] [--lockstep] [--cycles N] [--until-released]
 */
#define _POSIX_C_SOURCE 200809L
#define PI 3.14159265358979323846
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sched.h>
#include <sys/mman.h>
#include <sys/resource.h>
#include <unistd.h>
#include <time.h>

#include "tdyn_bridge.h"

/* The paper's arm and environment (deploy/scenarios/paper.toml, [plant]). */
static const double L1 = 2.0, LC1 = 1.0, LC2 = 1.0, L2 = 2.0;
static const double M1 = 10.0, M2 = 10.0, I1 = 3.3333333333333335, I2 = 3.3333333333333335;
static const double G = 9.81;
static const double Y_MIN = 2.0, Y_MAX = 3.0;        /* the surface exists here [m] */
static const double STEP_START = 2.25, STEP_END = 2.75, STEP_DEPTH = 0.01;
static const double K_E = 1.0e6, C_E = 0.0;          /* N/m, N s/m (M_E = 0) */
static const int SUBSTEPS = 10;                      /* RK4 at 10 kHz */
static const double PERIOD_S = 0.001;

typedef struct {
    double q[2], qd[2];
} arm_state;

static double surface_z(double y) {
    if (y < STEP_START) return 0.0;
    if (y > STEP_END) return -STEP_DEPTH;
    double phase = PI * (y - 0.5 * (STEP_START + STEP_END)) / (STEP_END - STEP_START);
    return -0.5 * STEP_DEPTH * (1.0 + sin(phase));
}

static void tip(const double q[2], double *y, double *z) {
    *y = L1 * cos(q[0]) + L2 * cos(q[0] + q[1]);
    *z = L1 * sin(q[0]) + L2 * sin(q[0] + q[1]);
}

/* Force of the tool on the environment along z (<= 0: it pushes down; 0 in free space). */
static double contact_fz(const double q[2], const double qd[2]) {
    double y, z;
    tip(q, &y, &z);
    if (y < Y_MIN || y > Y_MAX) return 0.0;
    double pen = z - surface_z(y);
    if (pen >= 0.0) return 0.0;
    double jz0 = L1 * cos(q[0]) + L2 * cos(q[0] + q[1]), jz1 = L2 * cos(q[0] + q[1]);
    double f = C_E * (jz0 * qd[0] + jz1 * qd[1]) + K_E * pen;
    return f < 0.0 ? f : 0.0; /* it never pulls */
}

/* qdd from M qdd + v = tau - Jz^T f_z. */
static void accel(const double q[2], const double qd[2], const double tau[2], double qdd[2]) {
    double a = M1 * LC1 * LC1 + I1 + I2 + M2 * (L1 * L1 + LC2 * LC2);
    double b = M2 * L1 * LC2, d = M2 * LC2 * LC2 + I2;
    double gy1 = (M1 * LC1 + M2 * L1) * G, gy2 = M2 * LC2 * G;
    double c2 = cos(q[1]), h = b * sin(q[1]);
    double m11 = a + 2.0 * b * c2, m12 = d + b * c2, m22 = d;
    double c12 = cos(q[0] + q[1]);
    double v0 = -h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]) + gy1 * cos(q[0]) + gy2 * c12;
    double v1 = h * qd[0] * qd[0] + gy2 * c12;
    double fz = contact_fz(q, qd);
    double r0 = tau[0] - v0 - (L1 * cos(q[0]) + L2 * c12) * fz;
    double r1 = tau[1] - v1 - L2 * c12 * fz;
    double det = m11 * m22 - m12 * m12;
    qdd[0] = (m22 * r0 - m12 * r1) / det;
    qdd[1] = (m11 * r1 - m12 * r0) / det;
}

/* One period under a constant torque, classical RK4. */
static void step(arm_state *s, const double tau[2]) {
    double h = PERIOD_S / SUBSTEPS;
    for (int i = 0; i < SUBSTEPS; i++) {
        double q[2], qd[2], k1[2], k2[2], k3[2], k4[2], q2[2], qd2[2], q3[2], qd3[2], q4[2], qd4[2];
        memcpy(q, s->q, sizeof q);
        memcpy(qd, s->qd, sizeof qd);
        accel(q, qd, tau, k1);
        for (int j = 0; j < 2; j++) { q2[j] = q[j] + 0.5 * h * qd[j]; qd2[j] = qd[j] + 0.5 * h * k1[j]; }
        accel(q2, qd2, tau, k2);
        for (int j = 0; j < 2; j++) { q3[j] = q[j] + 0.5 * h * qd2[j]; qd3[j] = qd[j] + 0.5 * h * k2[j]; }
        accel(q3, qd3, tau, k3);
        for (int j = 0; j < 2; j++) { q4[j] = q[j] + h * qd3[j]; qd4[j] = qd[j] + h * k3[j]; }
        accel(q4, qd4, tau, k4);
        for (int j = 0; j < 2; j++) {
            s->q[j] = q[j] + h / 6.0 * (qd[j] + 2.0 * qd2[j] + 2.0 * qd3[j] + qd4[j]);
            s->qd[j] = qd[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        }
    }
}

static tdyn_bridge *bridge = NULL;
static volatile sig_atomic_t stop = 0;

static void on_signal(int sig) {
    (void)sig;
    stop = 1;
    tdyn_bridge_interrupt(bridge); /* async-signal-safe: ends a wait in progress */
}

static int fail(const char *what, int rc) {
    fprintf(stderr, "paper_plant: %s failed (%d): %s\n", what, rc, tdyn_last_error());
    tdyn_bridge_close(bridge);
    return 1;
}

static uint64_t now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

int main(int argc, char **argv) {
    const char *prefix = NULL;
    int lockstep = 0, until_released = 0;
    unsigned long long cycles = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--prefix") && i + 1 < argc) prefix = argv[++i];
        else if (!strcmp(argv[i], "--lockstep")) lockstep = 1;
        else if (!strcmp(argv[i], "--until-released")) until_released = 1;
        else if (!strcmp(argv[i], "--cycles") && i + 1 < argc) cycles = strtoull(argv[++i], NULL, 10);
        else {
            fprintf(stderr, "usage: %s [--prefix P] [--lockstep] [--cycles N] [--until-released]\n", argv[0]);
            return 2;
        }
    }

    tdyn_bridge_config cfg;
    tdyn_bridge_config_init(&cfg, 2);
    cfg.prefix = prefix;
    cfg.clock = lockstep ? TDYN_CLOCK_LOCKSTEP : TDYN_CLOCK_REALTIME;
    cfg.simulated = 1;
    for (int j = 0; j < 2; j++) { /* the paper's [plant.bridge] */
        cfg.safe_damping_nms_per_rad[j] = 60.0;
        cfg.tau_max_nm[j] = 1500.0;
        cfg.tau_rate_max_nm_per_s[j] = 1.5e5;
    }
    int rc = tdyn_bridge_open(&cfg, &bridge);
    if (rc != TDYN_OK) return fail("tdyn_bridge_open", rc);
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    /* In real time, the loop thread asks for what plant-sim takes by default: SCHED_FIFO one
     * above the controller (81; it stands for the drives, whose cycle an overrunning
     * controller must never delay) and locked memory. Without the rights: one warning, and
     * on. After tdyn_bridge_open, so threads it started stay on the normal scheduler. */
    if (!lockstep) {
        struct sched_param sp = {.sched_priority = 81};
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0)
            fprintf(stderr, "paper_plant: warning: no SCHED_FIFO 81 (need CAP_SYS_NICE or an rtprio limit): running on the normal scheduler\n");
        /* Only where all memory may be locked (root, taken here for CAP_IPC_LOCK, or no
         * limit): under a finite limit MCL_FUTURE would make later allocations fail. */
        struct rlimit ml;
        if (geteuid() != 0 && (getrlimit(RLIMIT_MEMLOCK, &ml) != 0 || ml.rlim_cur != RLIM_INFINITY))
            fprintf(stderr, "paper_plant: warning: memory not locked (RLIMIT_MEMLOCK is finite)\n");
        else if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
            fprintf(stderr, "paper_plant: warning: cannot lock memory (need CAP_IPC_LOCK)\n");
    }

    /* Start at rest with the tip 2 mm above the surface, elbow up (q2 < 0). */
    arm_state s = {{0, 0}, {0, 0}};
    double y0 = 2.05, z0 = 0.002, r2 = y0 * y0 + z0 * z0;
    s.q[1] = -acos((r2 - L1 * L1 - L2 * L2) / (2.0 * L1 * L2));
    s.q[0] = atan2(z0, y0) - atan2(L2 * sin(s.q[1]), L1 + L2 * cos(s.q[1]));

    uint64_t period_ns = cfg.period_ns, next_ns = now_ns() + period_ns;
    for (unsigned long long k = 0; !stop && (cycles == 0 || k < cycles); k++) {
        tdyn_reading r;
        memset(&r, 0, sizeof r);
        memcpy(r.q_rad, s.q, sizeof s.q);
        memcpy(r.qd_rad_s, s.qd, sizeof s.qd);
        r.force_n[2] = contact_fz(s.q, s.qd); /* world axes: the arm moves in y-z, f_y = 0 */
        if (r.force_n[2] < 0.0) r.plant_flags |= TDYN_PLANT_IN_CONTACT;
        rc = tdyn_bridge_publish(bridge, &r, NULL);
        if (rc < 0 && rc != TDYN_ERR_BUS) return fail("tdyn_bridge_publish", rc);

        tdyn_command cmd;
        if (lockstep) {
            do rc = tdyn_bridge_wait_torque(bridge, 100000000ull, &cmd);
            while (rc == TDYN_TIMEOUT && !stop);
        } else {
            /* Watch for the answer until just before the next tick, then sleep to it. */
            uint64_t now = now_ns(), margin = 50000;
            rc = tdyn_bridge_wait_torque(bridge, next_ns > now + margin ? next_ns - now - margin : 0, &cmd);
            struct timespec t = {(time_t)(next_ns / 1000000000ull), (long)(next_ns % 1000000000ull)};
            while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) != 0 && !stop) {}
            next_ns += period_ns;
        }
        if (rc == TDYN_TIMEOUT || rc == TDYN_INTERRUPTED) break;
        if (rc != TDYN_OK) return fail("tdyn_bridge_wait_torque", rc);

        if (cmd.apply == TDYN_APPLY_BRAKE) {
            s.qd[0] = s.qd[1] = 0.0; /* on the brakes: the arm holds its pose */
        } else {
            step(&s, cmd.tau_nm);
        }
        tdyn_controller_info c;
        tdyn_bridge_read_controller(bridge, &c);
        if (until_released && c.released) break;
    }

    tdyn_bridge_counts n;
    tdyn_bridge_read_counts(bridge, &n);
    double y, z;
    tip(s.q, &y, &z);
    printf("paper_plant: %llu cycles, %llu missed, %llu braked, %llu safe, %llu foreign, %llu rejected; "
           "end to end p50 %llu us; tip at (%.4f, %.4f) m\n",
           (unsigned long long)n.cycles, (unsigned long long)n.missed_torques,
           (unsigned long long)n.braked_cycles, (unsigned long long)n.safe_cycles,
           (unsigned long long)n.foreign_torques, (unsigned long long)n.rejected_torques,
           (unsigned long long)(n.end_to_end.p50_ns / 1000), y, z);
    tdyn_bridge_close(bridge);
    return 0;
}
