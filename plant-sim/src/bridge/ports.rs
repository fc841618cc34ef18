//! The plant's connection to its robot's bus: the iceoryx2 ports, with every failure counted
//! (a publish that fails, a receive or wait that errs), never ignored.

use std::time::Duration;

use tdyn_protocol::{
    Bus, BusError, ForceSensor, JointState, JointTorque, Listener, PlantStatus, Pub, Sub,
};

/// The ports of one plant or bridge.
#[derive(Debug)]
pub struct PlantPorts {
    state_pub: Pub<JointState>,
    force_pub: Pub<ForceSensor>,
    status_pub: Pub<PlantStatus>,
    torque_sub: Sub<JointTorque>,
    torque_ev: Listener,
    bus_errors: u64,
}

impl PlantPorts {
    /// Opens every port of a plant on `bus`.
    pub fn open(bus: &Bus) -> Result<PlantPorts, BusError> {
        Ok(PlantPorts {
            state_pub: bus.publisher::<JointState>()?,
            force_pub: bus.publisher::<ForceSensor>()?,
            status_pub: bus.publisher::<PlantStatus>()?,
            torque_sub: bus.subscriber::<JointTorque>()?,
            torque_ev: bus.listener::<JointTorque>()?,
            bus_errors: 0,
        })
    }

    /// Failures so far.
    pub fn bus_errors(&self) -> u64 {
        self.bus_errors
    }

    /// Publishes a cycle's force then state (the controller wakes on the state, so the force
    /// must already be there).
    pub fn publish_pair(&mut self, force: &ForceSensor, state: &JointState) {
        let ok = self.force_pub.publish(force).is_ok() & self.state_pub.publish(state).is_ok();
        if !ok {
            self.bus_errors += 1;
        }
    }

    /// Publishes a status sample.
    pub fn publish_status(&mut self, status: &PlantStatus) {
        if self.status_pub.publish(status).is_err() {
            self.bus_errors += 1;
        }
    }

    /// Hands every torque received since the last call to `f`, in order.
    pub fn take_each_torque(&mut self, f: impl FnMut(&JointTorque)) {
        if self.torque_sub.take_each(f).is_err() {
            self.bus_errors += 1;
        }
    }

    /// Blocks up to `timeout` for the torque event.
    pub fn wait_torque(&mut self, timeout: Duration) {
        if self.torque_ev.wait(timeout).is_err() {
            self.bus_errors += 1;
        }
    }
}
