/* A minimal tdyn bridge in C: two joints of unit inertia stand in for the robot's SDK. */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "tdyn_bridge.h"

static double q[2], qd[2]; /* the "robot": qdd = tau, integrated over each 1 ms period */

int main(int argc, char **argv) {
    long periods = argc > 1 ? atol(argv[1]) : -1; /* -1: run until killed */
    tdyn_bridge_config cfg;
    tdyn_bridge_config_init(&cfg, 2);  /* prefix from $TDYN_PREFIX, real-time clock, 1 kHz */
    for (int j = 0; j < 2; j++) {      /* the drive's own limits: no defaults */
        cfg.tau_max_nm[j] = 50.0;
        cfg.tau_rate_max_nm_per_s[j] = 5e4;
        cfg.safe_damping_nms_per_rad[j] = 2.0;
    }
    tdyn_bridge *b;
    if (tdyn_bridge_open(&cfg, &b) != TDYN_OK) {
        fprintf(stderr, "%s\n", tdyn_last_error());
        return 1;
    }
    struct timespec tick;
    clock_gettime(CLOCK_MONOTONIC, &tick);
    long k = 0, braked = 0;
    for (; periods < 0 || k < periods; k++) {
        tdyn_reading r = {0};
        for (int j = 0; j < 2; j++) { r.q_rad[j] = q[j]; r.qd_rad_s[j] = qd[j]; }
        tdyn_bridge_publish(b, &r, NULL);          /* force_sensor, joint_state k */
        tdyn_command c;
        tdyn_bridge_wait_torque(b, 800000, &c);    /* up to 0.8 ms for the answer to k */
        for (int j = 0; j < 2; j++) {
            if (c.apply == TDYN_APPLY_BRAKE) qd[j] = 0.0; /* no controller yet: brakes */
            else { qd[j] += c.tau_nm[j] * 1e-3; q[j] += qd[j] * 1e-3; }
        }
        braked += c.apply == TDYN_APPLY_BRAKE;
        tick.tv_nsec += 1000000;                   /* absolute 1 ms deadlines */
        if (tick.tv_nsec >= 1000000000) { tick.tv_sec++; tick.tv_nsec -= 1000000000; }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &tick, NULL);
    }
    printf("minimal: %ld periods, %ld on the brakes\n", k, braked);
    tdyn_bridge_close(b);
    return 0;
}
