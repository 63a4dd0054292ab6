"""`cinedrone sitl` and `cinedrone fly` against third-party MAVLink implementations.

The Rust tests check sitl and fly against each other, which cannot catch a mistake both
share (a wrong CRC extra, a field in the wrong unit, a PX4 convention misread). Here the
other end is always someone else's code:

* pymavlink, as a ground station, decodes everything sitl sends;
* the MAVSDK C++ library (through the `mavsdk` 4.x ctypes binding) flies sitl the way a
  MAVSDK application would: arm, take off, offboard, a square, land;
* pymavlink plays a minimal PX4 for `fly`, so fly's side is checked without our sitl;
* a pymavlink ground station takes the vehicle away from fly mid-flight, and the pilot
  has to win.

Every process started here is killed in a `finally`; ports are picked free per test.
"""

import errno
import json
import math
import os
import pathlib
import socket
import subprocess
import threading
import time

# MAVLink 2 and the common dialect, chosen before pymavlink builds its parser: sitl and fly
# speak only MAVLink 2 and only common messages, so anything else would show up as a frame
# pymavlink cannot decode instead of being hidden by a larger dialect.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink2 = mavutil.mavlink

WORLD = "blockworld-train"
ROUTE = "path"
# The default geodetic origin of built-in worlds (PX4 SITL's home): world (0, 0, 0).
LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0
MAP_W, MAP_D = 64.0, 220.0  # blockworld-train's size in m (x east, y north)

# PX4 custom modes: main mode in bits 16-23, AUTO sub-mode in bits 24-31.
PX4_POSCTL, PX4_AUTO, PX4_OFFBOARD = 3, 4, 6
PX4_TAKEOFF, PX4_LOITER = 2, 3


def px4_mode(custom_mode):
    """(main, sub) of a PX4 HEARTBEAT custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_custom_mode(main, sub=0):
    return (main << 16) | (sub << 24)


# --- geodesy: a local tangent plane at the origin, with WGS84's radii of curvature --------
# (what a flat-earth conversion over a 220 m map needs; written here from the textbook so
# that a mistake in fly's own conversion would show up as a position mismatch).
_A, _E2 = 6378137.0, 6.69437999014e-3


def _metres_per_degree():
    phi = math.radians(LAT0)
    w = math.sqrt(1.0 - _E2 * math.sin(phi) ** 2)
    meridional = _A * (1.0 - _E2) / w**3
    prime_vertical = _A / w
    return math.radians(meridional), math.radians(prime_vertical * math.cos(phi))


M_LAT, M_LON = _metres_per_degree()


def world_to_geodetic(x, y, z):
    return LAT0 + y / M_LAT, LON0 + x / M_LON, ALT0 + z


def geodetic_to_world(lat, lon, alt):
    return (lon - LON0) * M_LON, (lat - LAT0) * M_LAT, alt - ALT0


# --- processes and sockets -------------------------------------------------------------


def free_udp_port():
    # Bound and released at once: a small race with other programs, but nothing in this
    # file picks ports any other way.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(args, out_dir, name):
    """Starts `args` with stdout and stderr in out_dir/name.{out,err}.

    The release binary may be rebuilt while the tests run; starting it then fails with
    "text file busy" (or finds no file), so that is retried after 30 s a few times.
    """
    out_dir = pathlib.Path(out_dir)
    for attempt in range(4):
        stdout = open(out_dir / f"{name}.out", "w")
        stderr = open(out_dir / f"{name}.err", "w")
        try:
            proc = subprocess.Popen(args, stdout=stdout, stderr=stderr)
        except OSError as e:
            stdout.close()
            stderr.close()
            if e.errno in (errno.ETXTBSY, errno.ENOENT) and attempt < 3:
                time.sleep(30)
                continue
            raise
        # The child holds its own copies of the descriptors.
        stdout.close()
        stderr.close()
        return proc
    raise AssertionError("unreachable")


def output(out_dir, name):
    out_dir = pathlib.Path(out_dir)
    return (out_dir / f"{name}.out").read_text(), (out_dir / f"{name}.err").read_text()


def kill(proc):
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()


def start_sitl(cli, port, out_dir, *extra):
    args = [cli, "sitl", "--world", WORLD, "--route", ROUTE, "--listen", f"udp:127.0.0.1:{port}", "--timeout", "60", *extra]
    return spawn(args, out_dir, "sitl")


def gcs_connection(port):
    """A pymavlink ground station (system 255) sending to sitl, which answers any peer."""
    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)


def gcs_heartbeat(conn):
    conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE)


def wait_first_message(conn, proc, timeout=10.0):
    """Heartbeats until the vehicle answers: sitl only talks to peers it has heard from, and
    it may not have bound its port yet when we first send."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"sitl exited early with {proc.returncode}"
        gcs_heartbeat(conn)
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is not None:
            return m
    raise AssertionError(f"no message from sitl within {timeout} s")


def check_frames(msgs, who):
    """Every frame decoded by pymavlink's common dialect, as MAVLink 2."""
    bad = [m for m in msgs if m.get_type() == "BAD_DATA" or m.get_type().startswith("UNKNOWN")]
    assert not bad, f"{who}: {len(bad)} frames pymavlink could not decode, e.g. {bad[0]}"
    v1 = [m.get_type() for m in msgs if m.get_msgbuf()[0] != 0xFD]
    assert not v1, f"{who}: frames that are not MAVLink 2: {sorted(set(v1))}"


# --- 1. pymavlink decodes sitl ------------------------------------------------------------


def test_pymavlink_decodes_every_message_sitl_sends(cli, tmp_path):
    port = free_udp_port()
    sitl = conn = None
    try:
        sitl = start_sitl(cli, port, tmp_path)
        conn = gcs_connection(port)
        msgs = [wait_first_message(conn, sitl)]
        # ~3 s of the default streams, heartbeating as a ground station does.
        start = last_hb = time.monotonic()
        while time.monotonic() - start < 3.0:
            if time.monotonic() - last_hb > 1.0:
                gcs_heartbeat(conn)
                last_hb = time.monotonic()
            m = conn.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                msgs.append(m)

        # A supported request and a valid command sitl does not implement (a servo).
        conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_DO_SET_SERVO, 0, 9, 1500, 0, 0, 0, 0, 0)
        acks, version = {}, None
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and (len(acks) < 2 or version is None):
            m = conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            msgs.append(m)
            if m.get_type() == "COMMAND_ACK":
                acks[m.command] = m.result
            elif m.get_type() == "AUTOPILOT_VERSION":
                version = m
        assert sitl.poll() is None, "sitl exited while we talked to it"
    finally:
        kill(sitl)
        if conn is not None:
            conn.close()

    check_frames(msgs, "sitl")
    types = {m.get_type() for m in msgs}
    telemetry = {"HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "HOME_POSITION", "FOLLOW_TARGET"}
    assert telemetry <= types, f"missing: {sorted(telemetry - types)}"

    # The vehicle is system 1 component 1; the actor's beacon is a system of its own (2).
    by_type = {}
    for m in msgs:
        by_type.setdefault(m.get_type(), []).append(m)
    for t in telemetry - {"FOLLOW_TARGET"}:
        assert {(m.get_srcSystem(), m.get_srcComponent()) for m in by_type[t]} == {(1, 1)}, t
    assert {m.get_srcSystem() for m in by_type["FOLLOW_TARGET"]} == {2}

    # A landed, disarmed PX4 quadrotor in HOLD (AUTO.LOITER).
    hb = by_type["HEARTBEAT"][-1]
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert hb.type == mavlink2.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert px4_mode(hb.custom_mode) == (PX4_AUTO, PX4_LOITER)
    assert by_type["EXTENDED_SYS_STATE"][-1].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND

    # LOCAL_POSITION_NED streams at 20 Hz of the vehicle's clock (time_boot_ms).
    stamps = [m.time_boot_ms for m in by_type["LOCAL_POSITION_NED"]]
    assert stamps == sorted(stamps)
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)
    assert 17.0 <= rate <= 23.0, f"LOCAL_POSITION_NED at {rate:.1f} Hz"

    # Positions agree: home on the map, the landed vehicle at home and at local (0, 0, 0).
    home = by_type["HOME_POSITION"][-1]
    hx, hy, hz = geodetic_to_world(home.latitude / 1e7, home.longitude / 1e7, home.altitude / 1000.0)
    assert 0 < hx < MAP_W and 0 < hy < MAP_D and -0.1 < hz < 1.5, (hx, hy, hz)
    gp = by_type["GLOBAL_POSITION_INT"][-1]
    assert abs(gp.lat - home.latitude) <= 2 and abs(gp.lon - home.longitude) <= 2
    lp = by_type["LOCAL_POSITION_NED"][-1]
    assert math.hypot(lp.x, lp.y) < 0.01 and abs(lp.z) < 0.01
    assert by_type["GPS_RAW_INT"][-1].fix_type >= mavlink2.GPS_FIX_TYPE_3D_FIX
    actor = by_type["FOLLOW_TARGET"][-1]
    ax, ay, _ = geodetic_to_world(actor.lat / 1e7, actor.lon / 1e7, actor.alt)
    assert 0 < ax < MAP_W and 0 < ay < MAP_D, (ax, ay)

    # The request is accepted and answered; the unknown command is refused as unsupported.
    assert acks.get(mavlink2.MAV_CMD_REQUEST_MESSAGE) == mavlink2.MAV_RESULT_ACCEPTED, acks
    assert version is not None, "no AUTOPILOT_VERSION after REQUEST_MESSAGE"
    assert version.get_srcSystem() == 1
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert acks.get(mavlink2.MAV_CMD_DO_SET_SERVO) == mavlink2.MAV_RESULT_UNSUPPORTED, acks


# --- 2. MAVSDK flies sitl -----------------------------------------------------------------


def test_mavsdk_flies_a_square_on_sitl(cli, tmp_path):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

    port = free_udp_port()
    sitl = drone = None

    def wait(cond, timeout, what):
        # The wall clock: MAVSDK's calls block in wall time, and sitl runs at --speed 2.
        deadline = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            assert sitl.poll() is None, f"sitl exited ({sitl.returncode}) waiting for {what}"
            time.sleep(0.05)

    try:
        sitl = start_sitl(cli, port, tmp_path, "--speed", "2")
        drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        # udpout: MAVSDK speaks first (its heartbeats), which is what sitl waits for.
        drone.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = drone.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

        def ned():
            p = telemetry.position_velocity_ned().position
            return p.north_m, p.east_m, p.down_m

        wait(lambda: not math.isnan(ned()[0]), 5.0, "a local position")
        # MAVSDK read the heartbeat, EXTENDED_SYS_STATE and LOCAL_POSITION_NED as PX4's.
        assert telemetry.flight_mode() == FlightMode.HOLD
        assert not telemetry.armed()
        wait(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 3.0, "landed state")
        assert math.dist(ned(), (0.0, 0.0, 0.0)) < 0.05

        action.arm()
        wait(telemetry.armed, 3.0, "armed")
        action.takeoff()
        # PX4 climbs in AUTO.TAKEOFF and holds (AUTO.LOITER) once there.
        wait(lambda: telemetry.flight_mode() == FlightMode.HOLD and telemetry.landed_state() == LandedState.IN_AIR, 10.0, "the takeoff")
        down = ned()[2]
        assert -6.0 < down < -1.5, f"takeoff to {-down:.2f} m"

        offboard.set_position_ned(PositionNedYaw(0.0, 0.0, down, 0.0))
        # MAVSDK streams that setpoint at 20 Hz from here on. sitl (unlike PX4, which takes
        # offboard after one recent setpoint) wants more than 1 s of stream first, so
        # start() right away is refused; 1 wall s is 2 simulated s at --speed 2.
        time.sleep(1.0)
        offboard.start()
        wait(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0, "OFFBOARD")

        corners = [(4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (0.0, 0.0)]
        for n, e in corners:
            offboard.set_position_ned(PositionNedYaw(n, e, down, 0.0))
            wait(lambda: math.dist(ned(), (n, e, down)) < 0.5, 10.0, f"corner ({n}, {e})")
            # Still ours: no failsafe took the vehicle on the way.
            assert telemetry.flight_mode() == FlightMode.OFFBOARD

        offboard.stop()
        wait(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0, "HOLD after offboard")
        action.land()
        wait(lambda: telemetry.landed_state() == LandedState.ON_GROUND and not telemetry.armed(), 15.0, "landed and disarmed")
        # Landed where the square ended, back at the start corner.
        n, e, d = ned()
        assert math.hypot(n, e) < 1.0 and abs(d) < 0.2, (n, e, d)
    finally:
        if drone is not None:
            drone.destroy()
        kill(sitl)


# --- 3. fly against a vehicle played by pymavlink ----------------------------------------


class PyMavlinkPx4(threading.Thread):
    """A minimal PX4 quadrotor in pymavlink: modes, commands, a point mass, an actor beacon.

    Its clock (time_boot_ms) is the wall clock since it started, so "the vehicle's clock"
    and the receive times of fly's messages are the same scale. Everything fly sends is
    kept in `received` as (vehicle time, message) for the test to check.
    """

    def __init__(self, url, home_world, actor_start, actor_speed):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(url, source_system=1, source_component=1)
        # The actor's tracker is another system, as a phone running a follow-me app is.
        self.beacon = mavlink2.MAVLink(self.conn, srcSystem=2, srcComponent=1)
        self.home_world = home_world
        self.home_geo = world_to_geodetic(*home_world)
        self.actor_start, self.actor_speed = actor_start, actor_speed
        self.stop_flag = threading.Event()
        self.error = None
        self.received = []
        self.modes = []  # (t, custom_mode, why)
        self.t0 = time.monotonic()
        # State in the local NED frame, whose origin is home.
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.armed, self.landed = False, True
        self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_LOITER)
        self.target = [0.0, 0.0, 0.0]  # hold / takeoff position
        self.sp = None  # (t, p or None, v, a)
        self.sp_times = []
        self.stream_since = None

    def now(self):
        return time.monotonic() - self.t0

    def mode(self):
        return px4_mode(self.custom_mode)

    def set_mode(self, main, sub, why):
        self.custom_mode = px4_custom_mode(main, sub)
        self.modes.append((self.now(), self.custom_mode, why))
        if (main, sub) in ((PX4_AUTO, PX4_LOITER), (PX4_POSCTL, 0)):
            self.target = list(self.pos)
        # PX4 announces a mode change at once.
        self.heartbeat()

    def heartbeat(self):
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, self.custom_mode, state)

    def home_position(self):
        lat, lon, alt = self.home_geo
        self.conn.mav.home_position_send(round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)

    def actor_world(self, t):
        x, y = self.actor_start
        return x, y + self.actor_speed * t

    def run(self):
        try:
            self.loop()
        except Exception as e:  # handed to the test, which fails on it
            self.error = e

    def loop(self):
        due = {"hb": 0.0, "lpn": 0.0, "ess": 0.0, "home": 0.0, "actor": 0.0}
        last = self.now()
        while not self.stop_flag.is_set():
            while True:
                m = self.conn.recv_msg()
                if m is None:
                    break
                self.received.append((self.now(), m))
                self.handle(m)
            t = self.now()
            self.physics(t - last)
            last = t
            if self.mode() == (PX4_OFFBOARD, 0) and (self.sp is None or t - self.sp[0] > 0.5):
                # PX4's offboard-loss failsafe (COM_OF_LOSS_T, 0.5 s here as in sitl).
                self.set_mode(PX4_AUTO, PX4_LOITER, "failsafe")
            if t >= due["hb"]:
                due["hb"] = t + 0.5
                self.heartbeat()
            if t >= due["lpn"]:
                # On a 50 Hz grid (fly asks for 50 Hz); after a stall, no burst to catch up.
                due["lpn"] = max(due["lpn"] + 0.02, t - 0.02)
                self.conn.mav.local_position_ned_send(int(t * 1000), *self.pos, *self.vel)
            if t >= due["ess"]:
                due["ess"] = t + 0.5
                landed = mavlink2.MAV_LANDED_STATE_ON_GROUND if self.landed else mavlink2.MAV_LANDED_STATE_IN_AIR
                self.conn.mav.extended_sys_state_send(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed)
            if t >= due["home"]:
                due["home"] = t + 1.0
                self.home_position()
            if t >= due["actor"]:
                due["actor"] = t + 0.1
                lat, lon, alt = world_to_geodetic(*self.actor_world(t), 0.0)
                self.beacon.follow_target_send(int(t * 1000), 0b11, round(lat * 1e7), round(lon * 1e7), alt, [self.actor_speed, 0, 0], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], 0)
            time.sleep(0.002)

    def physics(self, dt):
        if not self.armed or self.landed or dt <= 0:
            return
        if self.mode() == (PX4_OFFBOARD, 0):
            _, p, v, a = self.sp
            p = p or self.pos
        else:
            p, v, a = self.target, [0.0] * 3, [0.0] * 3
        # A point mass with a PD position controller and PX4-like limits.
        acc = [a[i] + 4.0 * (p[i] - self.pos[i]) + 4.0 * (v[i] - self.vel[i]) for i in range(3)]
        norm = math.sqrt(sum(x * x for x in acc))
        if norm > 8.0:
            acc = [x * 8.0 / norm for x in acc]
        for i in range(3):
            self.vel[i] += acc[i] * dt
        speed = math.sqrt(sum(x * x for x in self.vel))
        if speed > 10.0:
            self.vel = [x * 10.0 / speed for x in self.vel]
        for i in range(3):
            self.pos[i] += self.vel[i] * dt
        if self.mode() == (PX4_AUTO, PX4_TAKEOFF) and abs(self.pos[2] - self.target[2]) < 0.1 and speed < 0.3:
            self.set_mode(PX4_AUTO, PX4_LOITER, "takeoff complete")

    def handle(self, m):
        t = m.get_type()
        if t == "COMMAND_LONG":
            self.command(m)
        elif t == "SET_POSITION_TARGET_LOCAL_NED" and m.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED:
            mask = m.type_mask
            p = None if mask & 0b111 else [m.x, m.y, m.z]
            v = [0.0] * 3 if mask & 0b111000 else [m.vx, m.vy, m.vz]
            a = [0.0] * 3 if mask & 0b111000000 else [m.afx, m.afy, m.afz]
            now = self.now()
            if not self.sp_times or now - self.sp_times[-1] > 0.5:
                self.stream_since = now
            self.sp = (now, p, v, a)
            self.sp_times = [s for s in self.sp_times if now - s <= 1.0] + [now]
        elif t == "TIMESYNC" and m.tc1 == 0:
            self.conn.mav.timesync_send(int(self.now() * 1e9), m.ts1)

    def command(self, c):
        C = mavlink2
        now, result = self.now(), C.MAV_RESULT_ACCEPTED
        if c.command == C.MAV_CMD_COMPONENT_ARM_DISARM:
            if c.param1 >= 0.5:
                result = C.MAV_RESULT_ACCEPTED if self.landed or self.armed else C.MAV_RESULT_DENIED
                self.armed = self.armed or self.landed
            elif self.landed:
                self.armed = False
            else:
                result = C.MAV_RESULT_DENIED
        elif c.command == C.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                result = C.MAV_RESULT_DENIED
            else:
                # param7: the altitude above mean sea level (NaN: 2.5 m above home).
                up = c.param7 - self.home_geo[2] if math.isfinite(c.param7) else 2.5
                self.landed = False
                self.set_mode(PX4_AUTO, PX4_TAKEOFF, "takeoff")
                self.target = [self.pos[0], self.pos[1], -up]
        elif c.command == C.MAV_CMD_DO_SET_MODE:
            main, sub = int(c.param2), int(c.param3)
            if main == PX4_OFFBOARD:
                recent = [s for s in self.sp_times if now - s <= 1.0]
                if not self.armed or self.landed:
                    result = C.MAV_RESULT_DENIED
                elif self.stream_since is None or now - self.stream_since < 1.0 or len(recent) <= 2:
                    result = C.MAV_RESULT_TEMPORARILY_REJECTED
                else:
                    self.set_mode(main, 0, "command")
            elif (main, sub) in ((PX4_AUTO, PX4_LOITER), (PX4_POSCTL, 0)):
                self.set_mode(main, sub, "command")
            else:
                result = C.MAV_RESULT_UNSUPPORTED
        elif c.command == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            pass  # fixed rates, as fast as or faster than fly asks for
        elif c.command == C.MAV_CMD_REQUEST_MESSAGE and int(c.param1) == C.MAVLINK_MSG_ID_HOME_POSITION:
            self.home_position()
        else:
            result = C.MAV_RESULT_UNSUPPORTED
        self.conn.mav.command_ack_send(c.command, result)


def test_fly_against_a_pymavlink_vehicle(cli, tmp_path):
    port = free_udp_port()
    # Home on the walking path's centre line (x = 32 m), south of the actor; the nearest
    # block (x 18-29 m, y 44-55 m) stays 3 m off the path the drone films along. Its GPS
    # altitude agrees with the map: the body's centre one radius (0.5 m) above the ground,
    # where sitl puts a landed vehicle too.
    home_world, actor_start = (32.0, 40.0, 0.5), (32.0, 48.0)
    log_dir = tmp_path / "log"
    fly = vehicle = None
    try:
        # fly listens; the vehicle sends to it, as a PX4 configured with a companion's
        # address does (the sitl tests use the other direction).
        fly = spawn([cli, "fly", "--connect", f"udpin:127.0.0.1:{port}", "--world", WORLD, "--policy", "back", "--duration", "8", "--log", str(log_dir)], tmp_path, "fly")
        vehicle = PyMavlinkPx4(f"udpout:127.0.0.1:{port}", home_world, actor_start, 1.4)
        vehicle.start()
        try:
            rc = fly.wait(timeout=40)
        except subprocess.TimeoutExpired:
            rc = None
        # A moment for the last messages (the final mode command's retries) to arrive.
        time.sleep(0.2)
    finally:
        kill(fly)
        if vehicle is not None:
            vehicle.stop_flag.set()
            vehicle.join(timeout=5)
            vehicle.conn.close()

    out, err = output(tmp_path, "fly")
    assert vehicle.error is None, f"the pymavlink vehicle failed: {vehicle.error!r}"
    assert rc == 0, f"fly exited {rc}\nstdout:\n{out}\nstderr:\n{err}\nmodes: {vehicle.modes}"
    assert "ended: Duration" in out, out

    received = vehicle.received
    msgs = [m for _, m in received]
    check_frames(msgs, "fly")
    # fly is a component of the vehicle's system: system 1, the onboard computer's id.
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(1, 191)}
    sent = {m.get_type() for m in msgs}
    wanted = {"COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED", "GIMBAL_MANAGER_SET_PITCHYAW", "NAMED_VALUE_INT", "TIMESYNC"}
    assert wanted <= sent, f"fly never sent {sorted(wanted - sent)}"

    # Arm, take off, then OFFBOARD, in that order.
    cmds = [(t, m) for t, m in received if m.get_type() == "COMMAND_LONG"]

    def first(pred, what):
        hits = [i for i, (_, m) in enumerate(cmds) if pred(m)]
        assert hits, f"fly never sent {what}"
        return hits[0]

    arm = first(lambda m: m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1, "arm")
    takeoff = first(lambda m: m.command == mavlink2.MAV_CMD_NAV_TAKEOFF, "takeoff")
    offboard = first(lambda m: m.command == mavlink2.MAV_CMD_DO_SET_MODE and int(m.param2) == PX4_OFFBOARD, "DO_SET_MODE OFFBOARD")
    assert arm < takeoff < offboard
    # The takeoff altitude is AMSL: the ground's 488 m plus a few metres.
    climb = cmds[takeoff][1].param7 - vehicle.home_geo[2]
    assert 1.0 < climb < 12.0, cmds[takeoff][1].param7
    # fly waited for the vehicle to get there: its first (hover) setpoint is at that height
    # in the vehicle's own frame.
    hover = [m for _, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"][0]
    assert abs(-hover.z - climb) < 0.35, (hover.z, climb)
    set_modes = [m for _, m in cmds if m.command == mavlink2.MAV_CMD_DO_SET_MODE]
    # PX4 reads param2/param3 as its own main/sub mode only with the custom-mode flag.
    assert all(int(m.param1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED for m in set_modes)
    last_mode = set_modes[-1]
    assert (int(last_mode.param2), int(last_mode.param3)) == (PX4_AUTO, PX4_LOITER), "the last mode asked for is not HOLD"
    assert vehicle.mode() == (PX4_AUTO, PX4_LOITER)
    assert not [w for _, _, w in vehicle.modes if w == "failsafe"], vehicle.modes

    # Filming: from our OFFBOARD until fly's HOLD command; setpoints at 20 Hz of our clock.
    t_off = [t for t, mode, _ in vehicle.modes if px4_mode(mode) == (PX4_OFFBOARD, 0)][0]
    t_hold = [t for t, m in cmds if m.command == mavlink2.MAV_CMD_DO_SET_MODE and int(m.param2) == PX4_AUTO][0]
    sps = [(t, m) for t, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    filming = [(t, m) for t, m in sps if t_off <= t <= t_hold]
    assert t_hold - t_off > 7.5, f"filmed {t_hold - t_off:.1f} s"
    rate = (len(filming) - 1) / (filming[-1][0] - filming[0][0])
    assert rate >= 18.0, f"setpoints at {rate:.1f} Hz while filming"
    # Stamped with our clock (time_boot_ms of LOCAL_POSITION_NED), a tick ahead at most.
    lag = [m.time_boot_ms / 1000.0 - t for t, m in filming]
    assert -0.2 < min(lag) and max(lag) < 0.3, (min(lag), max(lag))
    # And none once fly gave the vehicle back.
    assert not [t for t, _ in sps if t > t_hold], "setpoints after the HOLD command"

    gimbal = [m for m in msgs if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"]
    assert gimbal and all(m.target_system == 1 for m in gimbal)
    # The camera looks down at the actor (pitch negative, radians).
    assert all(-math.pi / 2 <= m.pitch < 0 for m in gimbal)
    # The back shot of `--policy back`, announced by name ("shot", the shot's index).
    shots = [m for m in msgs if m.get_type() == "NAMED_VALUE_INT"]
    assert all(m.name == "shot" for m in shots) and len({m.value for m in shots}) == 1, [(m.name, m.value) for m in shots]

    # Where it filmed from: behind the actor walking north (south of it, on the path, a few
    # metres up). A north/east or up/down mix-up in fly's frames would put it elsewhere.
    n, e, d = vehicle.target  # held since fly's HOLD
    x, y, z = home_world[0] + e, home_world[1] + n, home_world[2] - d
    actor_x, actor_y = vehicle.actor_world(t_hold)
    assert abs(x - actor_x) < 1.5 and 3.0 < actor_y - y < 15.0 and 1.5 < z < 10.0, ((x, y, z), (actor_x, actor_y))

    rows = [json.loads(line) for line in (log_dir / "flight.jsonl").read_text().splitlines()]
    film = [r for r in rows if r["phase"] == "film"]
    assert len(film) > 100, f"{len(film)} film rows"
    # fly placed the vehicle and the actor where we did: both ends' geodesy agree (a
    # spherical-earth conversion would already be ~7 cm off at home).
    first_row = rows[0]
    assert math.dist(first_row["pos"], home_world) < 0.05, first_row["pos"]
    # (Horizontally until filming moves it: the hover before OFFBOARD is over home.)
    assert all(math.dist(r["pos"][:2], home_world[:2]) < 0.05 for r in rows if r["phase"] == "stream")
    ax, ay = vehicle.actor_world(first_row["vehicle_t"] - first_row["fix_age_s"])
    assert math.dist(first_row["actor_fix"], (ax, ay)) < 0.15, (first_row["actor_fix"], (ax, ay))


# --- 4. the pilot takes the vehicle back --------------------------------------------------


def test_pilot_mode_switch_wins(cli, tmp_path):
    port = free_udp_port()
    record = tmp_path / "record.json"
    sitl = fly = gcs = None
    try:
        sitl = start_sitl(cli, port, tmp_path, "--speed", "2", "--record", str(record))
        gcs = gcs_connection(port)
        wait_first_message(gcs, sitl)
        fly = spawn([cli, "fly", "--connect", f"udpout:127.0.0.1:{port}", "--world", WORLD, "--policy", "back"], tmp_path, "fly")

        # Watch the vehicle's heartbeats; the simulated clock is LOCAL_POSITION_NED's.
        vehicle_ms, offboard_ms, switched = 0, None, False
        ack = None
        deadline = time.monotonic() + 30.0
        last_hb = 0.0
        while ack is None:
            assert time.monotonic() < deadline, "no OFFBOARD or no answer to the pilot's mode switch"
            # Once the pilot has switched, fly may end (as it should) before the vehicle's
            # answer reaches us: on a loaded machine it did.
            assert sitl.poll() is None and (switched or fly.poll() is None), f"sitl {sitl.poll()}, fly {fly.poll()}"
            if time.monotonic() - last_hb > 1.0:
                gcs_heartbeat(gcs)
                last_hb = time.monotonic()
            m = gcs.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_srcSystem() != 1:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                vehicle_ms = max(vehicle_ms, m.time_boot_ms)
            elif m.get_type() == "HEARTBEAT" and offboard_ms is None and px4_mode(m.custom_mode)[0] == PX4_OFFBOARD:
                offboard_ms = vehicle_ms
            elif m.get_type() == "COMMAND_ACK" and switched and m.command == mavlink2.MAV_CMD_DO_SET_MODE:
                ack = m.result
            if offboard_ms is not None and not switched and vehicle_ms - offboard_ms >= 4000:
                # The pilot flips the mode switch to POSCTL: DO_SET_MODE(custom, POSCTL).
                gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, PX4_POSCTL, 0, 0, 0, 0, 0)
                switched = True
        assert ack == mavlink2.MAV_RESULT_ACCEPTED

        try:
            fly_rc = fly.wait(timeout=5)
        except subprocess.TimeoutExpired:
            fly_rc = None
        # The episode runs on (26 simulated s at 2x) and the record is written at its end.
        try:
            sitl_rc = sitl.wait(timeout=30)
        except subprocess.TimeoutExpired:
            sitl_rc = None
    finally:
        kill(fly)
        kill(sitl)
        if gcs is not None:
            gcs.close()

    out, err = output(tmp_path, "fly")
    assert fly_rc == 0, f"fly exited {fly_rc}\nstdout:\n{out}\nstderr:\n{err}"
    assert "ended: Pilot" in out, out
    assert sitl_rc == 0, output(tmp_path, "sitl")

    rec = json.loads(record.read_text())
    events = rec["events"]
    pilot = [i for i, e in enumerate(events) if e["kind"] == "mode" and e["detail"].startswith("Position by system 255")]
    assert pilot, [e for e in events if e["kind"] == "mode"]
    at = events[pilot[0]]["t"]
    # fly stopped commanding at once: its last setpoint came within 0.5 s of the switch.
    assert rec["flight"]["last_setpoint_s"] - at <= 0.5, (rec["flight"]["last_setpoint_s"], at)
    # And it never took the vehicle back.
    later = [e for e in events[pilot[0] + 1 :] if e["kind"] == "mode" and "Offboard" in e["detail"]]
    assert not later, later
