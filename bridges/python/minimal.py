"""A minimal tdyn bridge in Python: two joints of unit inertia stand in for the robot."""
import sys
import time

import tdyn_bridge

periods = int(sys.argv[1]) if len(sys.argv) > 1 else -1  # -1: run until killed
q, qd = [0.0, 0.0], [0.0, 0.0]  # the "robot": qdd = tau, integrated over each 1 ms period
braked = 0
with tdyn_bridge.Bridge(2, tau_max_nm=[50, 50], tau_rate_max_nm_per_s=[5e4, 5e4],
                        safe_damping_nms_per_rad=[2, 2]) as bridge:  # prefix: $TDYN_PREFIX
    tick = time.monotonic()
    k = 0
    while periods < 0 or k < periods:
        bridge.publish(q, qd)                    # force_sensor, joint_state k
        cmd = bridge.wait_torque(0.0008)         # up to 0.8 ms for the answer to k
        for j in range(2):
            if cmd.brake:                        # no controller yet: the brakes
                qd[j] = 0.0
            else:
                qd[j] += cmd.tau_nm[j] * 1e-3
                q[j] += qd[j] * 1e-3
        braked += cmd.brake
        tick += 0.001
        time.sleep(max(0.0, tick - time.monotonic()))
        k += 1
print(f"minimal: {k} periods, {braked} on the brakes")
