"""tdyn_bridge: a tdyn bridge endpoint in Python, over the C ABI of tdyn-bridge-c.

A thin ctypes layer over ``libtdyn_bridge_c.so`` (no compiled extension): the structs of
``bridge-c/include/tdyn_bridge.h`` declared again here and checked against the library's own
sizes when it is loaded, and a :class:`Bridge` whose methods are the C functions. The
endpoint behind it is the Rust bridge runner's: it claims the robot's plant role, binds one
controller, enforces the plant's own torque and rate limits, keeps the arm on its brakes
until the first command, holds the last torque for ``hold_cycles`` missed periods, then
applies the safe torque ``-D qd``.

One period of a bridge::

    with Bridge(dof=2, prefix="robot1", tau_max_nm=[1500, 1500],
                tau_rate_max_nm_per_s=[1.5e5, 1.5e5], safe_damping_nms_per_rad=[60, 60]) as b:
        while running:
            b.publish(q, qd, force_n=(0.0, f_y, f_z))   # the tool's force ON the environment
            cmd = b.wait_torque(timeout_s=0.0009)      # real time: the newest torque
            if cmd.brake:
                hold_on_brakes()
            else:
                apply(cmd.tau[:2])

The library is found at ``$TDYN_BRIDGE_LIB``, else in ``target/release`` (or
``$CARGO_TARGET_DIR/release``) of the repository this file is in; build it with
``cargo build --release -p tdyn-bridge-c``. A :class:`Bridge` belongs to the thread that
opened it.
"""

import ctypes
import os
import pathlib

MAX_DOF = 8
ABI_VERSION = 1
PROTOCOL_VERSION = 2

OK = 0
TIMEOUT = 1
INTERRUPTED = 2

CLOCK_REALTIME = 0
CLOCK_LOCKSTEP = 1
APPLY_BRAKE = 0
APPLY_TORQUE = 1

MODE_NAMES = {0: "waiting", 1: "run", 2: "safe", 3: "stopped", 255: "none"}

PLANT_SIMULATED = 1 << 0
PLANT_HOLDING_TORQUE = 1 << 1
PLANT_SAFE_TORQUE = 1 << 2
PLANT_DIVERGED = 1 << 3
PLANT_IN_CONTACT = 1 << 4
PLANT_LOCKSTEP = 1 << 5
PLANT_BRAKED = 1 << 6

SENSOR_FAULT_INVALID = 1
SENSOR_FAULT_SATURATED = 2

_Dof = ctypes.c_double * MAX_DOF
_Vec3 = ctypes.c_double * 3


class Config(ctypes.Structure):
    """``tdyn_bridge_config``."""

    _fields_ = [
        ("abi_version", ctypes.c_uint32),
        ("dof", ctypes.c_uint32),
        ("prefix", ctypes.c_char_p),
        ("root", ctypes.c_char_p),
        ("clock", ctypes.c_uint32),
        ("force_components", ctypes.c_uint32),
        ("period_ns", ctypes.c_uint64),
        ("hold_cycles", ctypes.c_uint64),
        ("status_every_cycles", ctypes.c_uint64),
        ("republish_ns", ctypes.c_uint64),
        ("safe_damping_nms_per_rad", _Dof),
        ("tau_max_nm", _Dof),
        ("tau_rate_max_nm_per_s", _Dof),
        ("simulated", ctypes.c_uint32),
        ("log_events", ctypes.c_uint32),
    ]


class Reading(ctypes.Structure):
    """``tdyn_reading``."""

    _fields_ = [
        ("q_rad", _Dof),
        ("qd_rad_s", _Dof),
        ("force_n", _Vec3),
        ("moment_nm", _Vec3),
        ("plant_flags", ctypes.c_uint32),
        ("sensor_faults", ctypes.c_uint32),
    ]


class Command(ctypes.Structure):
    """``tdyn_command``: the period's decision."""

    _fields_ = [
        ("tau_nm", _Dof),
        ("apply", ctypes.c_uint32),
        ("plant_flags", ctypes.c_uint32),
        ("fresh", ctypes.c_uint32),
        ("answered", ctypes.c_uint32),
        ("controller_mode", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("controller_id", ctypes.c_uint64),
        ("answers_seq", ctypes.c_uint64),
        ("end_to_end_ns", ctypes.c_uint64),
    ]

    @property
    def brake(self):
        """No controller has commanded yet: hold the pose on the brakes, no torque."""
        return self.apply == APPLY_BRAKE

    @property
    def tau(self):
        """The torque to apply [N m], all ``MAX_DOF`` entries (zeros past ``dof``)."""
        return list(self.tau_nm)

    @property
    def mode(self):
        """Mode of the newest accepted command ("run", "safe", "stopped", ..., "none")."""
        return MODE_NAMES.get(self.controller_mode, "unknown")


class ControllerInfo(ctypes.Structure):
    """``tdyn_controller_info``: the controller as the bridge sees it."""

    _fields_ = [
        ("controller_id", ctypes.c_uint64),
        ("present", ctypes.c_uint32),
        ("mode", ctypes.c_uint32),
        ("released", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("missed_cycles", ctypes.c_uint64),
        ("commands", ctypes.c_uint64),
    ]


class Figures(ctypes.Structure):
    """``tdyn_figures`` [ns]."""

    _fields_ = [
        (name, ctypes.c_uint64)
        for name in ("count", "min_ns", "p50_ns", "p99_ns", "p999_ns", "max_ns")
    ]


class Counts(ctypes.Structure):
    """``tdyn_bridge_counts``."""

    _fields_ = [
        (name, ctypes.c_uint64)
        for name in (
            "cycles",
            "missed_torques",
            "max_consecutive_missed",
            "safe_cycles",
            "safe_entries",
            "braked_cycles",
            "rejected_torques",
            "foreign_torques",
            "saturated_torques",
            "rate_limited_torques",
            "bus_errors",
        )
    ] + [("end_to_end", Figures)]


_STRUCTS = [(1, Config), (2, Reading), (3, Command), (4, ControllerInfo), (5, Counts)]


class BridgeError(RuntimeError):
    """A call failed; ``code`` is the C ABI's (negative) error code, the text says what to do."""

    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


def _default_library():
    env = os.environ.get("TDYN_BRIDGE_LIB")
    if env:
        return pathlib.Path(env)
    repo = pathlib.Path(__file__).resolve().parents[2]
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", repo / "target"))
    return target / "release" / "libtdyn_bridge_c.so"


_lib = None


def load_library(path=None):
    """Loads (once) and checks the C library: its ABI version and the size of every struct
    declared here. ``path``: the ``.so``; default ``$TDYN_BRIDGE_LIB`` or the repository's
    ``target/release``."""
    global _lib
    if _lib is not None and path is None:
        return _lib
    path = pathlib.Path(path) if path else _default_library()
    if not path.exists():
        raise BridgeError(
            -1,
            f"{path} does not exist: build it with `cargo build --release -p tdyn-bridge-c`, "
            "or point $TDYN_BRIDGE_LIB at libtdyn_bridge_c.so",
        )
    lib = ctypes.CDLL(str(path))
    lib.tdyn_bridge_abi_version.restype = ctypes.c_uint32
    lib.tdyn_bridge_sizeof.restype = ctypes.c_size_t
    lib.tdyn_bridge_sizeof.argtypes = [ctypes.c_uint32]
    abi = lib.tdyn_bridge_abi_version()
    if abi != ABI_VERSION:
        raise BridgeError(
            -5, f"{path} speaks C ABI {abi}, this module ABI {ABI_VERSION}: use the tdyn_bridge.py of the same tdyn release"
        )
    for which, struct in _STRUCTS:
        theirs, ours = lib.tdyn_bridge_sizeof(which), ctypes.sizeof(struct)
        if theirs != ours:
            raise BridgeError(
                -5,
                f"{struct.__name__} is {ours} bytes here and {theirs} in {path}: the module and the library disagree on the layout",
            )
    handle = ctypes.c_void_p
    lib.tdyn_last_error.restype = ctypes.c_char_p
    lib.tdyn_bridge_config_init.argtypes = [ctypes.POINTER(Config), ctypes.c_uint32]
    lib.tdyn_bridge_open.argtypes = [ctypes.POINTER(Config), ctypes.POINTER(handle)]
    lib.tdyn_bridge_open.restype = ctypes.c_int32
    lib.tdyn_bridge_publish.argtypes = [handle, ctypes.POINTER(Reading), ctypes.POINTER(ctypes.c_uint64)]
    lib.tdyn_bridge_publish.restype = ctypes.c_int32
    lib.tdyn_bridge_wait_torque.argtypes = [handle, ctypes.c_uint64, ctypes.POINTER(Command)]
    lib.tdyn_bridge_wait_torque.restype = ctypes.c_int32
    lib.tdyn_bridge_read_controller.argtypes = [handle, ctypes.POINTER(ControllerInfo)]
    lib.tdyn_bridge_read_controller.restype = ctypes.c_int32
    lib.tdyn_bridge_read_counts.argtypes = [handle, ctypes.POINTER(Counts)]
    lib.tdyn_bridge_read_counts.restype = ctypes.c_int32
    lib.tdyn_bridge_interrupt.argtypes = [handle]
    lib.tdyn_bridge_close.argtypes = [handle]
    _lib = lib
    return lib


def _fill(array, values, what, dof):
    values = list(values)
    if len(values) < dof:
        raise BridgeError(-1, f"{what}: {len(values)} values for {dof} joints")
    for i in range(MAX_DOF):
        array[i] = float(values[i]) if i < len(values) else 0.0


class Bridge:
    """An open bridge endpoint: the plant of one robot. Arguments are the fields of
    ``tdyn_bridge_config`` in SI units (seconds, not nanoseconds); ``tau_max_nm`` and
    ``tau_rate_max_nm_per_s`` have no default (they are the drive's)."""

    def __init__(
        self,
        dof,
        *,
        tau_max_nm,
        tau_rate_max_nm_per_s,
        safe_damping_nms_per_rad=None,
        prefix=None,
        root=None,
        lockstep=False,
        period_s=0.001,
        force_components=3,
        hold_cycles=20,
        status_every_cycles=100,
        republish_s=0.1,
        simulated=False,
        log_events=True,
        library=None,
    ):
        self._lib = load_library(library)
        self._handle = ctypes.c_void_p()
        self.dof = dof
        cfg = Config()
        self._lib.tdyn_bridge_config_init(ctypes.byref(cfg), dof)
        self._prefix = prefix.encode("ascii") if prefix is not None else None
        cfg.prefix = self._prefix
        self._root = root.encode("ascii") if root is not None else None
        cfg.root = self._root
        cfg.clock = CLOCK_LOCKSTEP if lockstep else CLOCK_REALTIME
        cfg.force_components = force_components
        cfg.period_ns = int(round(period_s * 1e9))
        cfg.hold_cycles = hold_cycles
        cfg.status_every_cycles = status_every_cycles
        cfg.republish_ns = int(round(republish_s * 1e9))
        _fill(cfg.tau_max_nm, tau_max_nm, "tau_max_nm", dof)
        _fill(cfg.tau_rate_max_nm_per_s, tau_rate_max_nm_per_s, "tau_rate_max_nm_per_s", dof)
        _fill(cfg.safe_damping_nms_per_rad, safe_damping_nms_per_rad or [0.0] * dof, "safe_damping_nms_per_rad", dof)
        cfg.simulated = int(bool(simulated))
        cfg.log_events = int(bool(log_events))
        self.lockstep = lockstep
        self._check(self._lib.tdyn_bridge_open(ctypes.byref(cfg), ctypes.byref(self._handle)))
        # Preallocated: a period creates no ctypes objects.
        self._reading = Reading()
        self._command = Command()
        self._seq = ctypes.c_uint64()

    def _check(self, rc):
        if rc < 0:
            raise BridgeError(rc, self._lib.tdyn_last_error().decode("utf-8", "replace"))
        return rc

    def publish(self, q_rad, qd_rad_s, force_n=(0.0, 0.0, 0.0), moment_nm=(0.0, 0.0, 0.0),
                plant_flags=0, sensor_faults=0):
        """Publishes the period's reading (force_sensor, then joint_state and its event);
        returns its seq. ``force_n``: the force the tool exerts ON the environment, world
        axes [N]; ``plant_flags``: ``PLANT_IN_CONTACT``, ``PLANT_DIVERGED``."""
        r = self._reading
        for i in range(self.dof):
            r.q_rad[i] = q_rad[i]
            r.qd_rad_s[i] = qd_rad_s[i]
        for i in range(3):
            r.force_n[i] = force_n[i]
            r.moment_nm[i] = moment_nm[i]
        r.plant_flags = plant_flags
        r.sensor_faults = sensor_faults
        self._check(self._lib.tdyn_bridge_publish(self._handle, ctypes.byref(r), ctypes.byref(self._seq)))
        return self._seq.value

    def wait_torque(self, timeout_s=0.0):
        """The period's decision (a :class:`Command`, reused between calls), or ``None``:
        lockstep without the answer within ``timeout_s`` (wait again), or interrupted."""
        rc = self._check(self._lib.tdyn_bridge_wait_torque(
            self._handle, int(max(timeout_s, 0.0) * 1e9), ctypes.byref(self._command)))
        return self._command if rc == OK else None

    def take_torque(self):
        """``wait_torque(0)``."""
        return self.wait_torque(0.0)

    def controller(self):
        """A :class:`ControllerInfo`: the bound controller, present, mode, released."""
        info = ControllerInfo()
        self._check(self._lib.tdyn_bridge_read_controller(self._handle, ctypes.byref(info)))
        return info

    def counts(self):
        """The endpoint's :class:`Counts`."""
        counts = Counts()
        self._check(self._lib.tdyn_bridge_read_counts(self._handle, ctypes.byref(counts)))
        return counts

    def interrupt(self):
        """Ends a wait in progress (from a signal handler or another thread)."""
        self._lib.tdyn_bridge_interrupt(self._handle)

    def close(self):
        """Publishes the last plant_status and releases the robot's plant role."""
        if self._handle:
            self._lib.tdyn_bridge_close(self._handle)
            self._handle = ctypes.c_void_p()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        if getattr(self, "_handle", None):
            self.close()
