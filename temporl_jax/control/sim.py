"""The simulated laser as an EPICS Channel Access device (caproto), loopback only.

    python -m temporl_jax.control.sim --prefix TEMPORL: [--port 5090] [--seed 0] [--drift random_walk ...]
    python -m temporl_jax.control.sim --laser results/laser-l1/laser.json ...   # a calibrated laser

serves ``simlaser.SimLaser`` under these process variables (``epics.PV_NAMES``):

=============================  ==============================================
``<P>GDD_SP`` ``TOD_SP`` ``FOD_SP``  stretcher setpoints, ps^2, ps^3, ps^4 (a put outside
                               the feasible region is refused)
``<P>GDD_RBV`` ... ``FOD_RBV``   readbacks
``<P>FIRE``                    put 1: fire one shot; the put completes when its
                               reading is posted
``<P>SHOT``                    shots fired so far (posted last, after the reading)
``<P>FWHM`` ``X`` ``PEAK``       FWHM ps, x = PI / PI_TL, peak intensity W/m^2
``<P>FROG``                    SHG-FROG trace, 64 x 64 float32 row by row (``--frog``)
``<P>SHOT_KNOBS``              the knobs the last shot was fired at
``<P>SHOT_TIME``               its time, unix seconds
``<P>SIM:NAN`` ``SIM:DELAY``     faults: the next n shots read NaN; each reading is
                               posted d seconds late (the put of FIRE waits too)
``<P>SIM:X_TRUE``              the noiseless x of the last shot (simulation only)
=============================  ==============================================

Every byte stays on 127.0.0.1: the server binds its TCP and UDP sockets to
127.0.0.1 only and sends beacons to 127.0.0.1 only (``loopback_environment``
sets the EPICS_CAS_* variables before caproto reads them; a non-loopback
value given is refused). ``--rate HZ`` makes it free-running (a shot every
1/HZ s, as a facility laser; FIRE still works); ``--lifetime S`` ends it
after S seconds (tests bound every server that way). It prints
``READY <prefix> port=<port>`` on stdout once it serves, after the physics
compiled and once its TCP and UDP sockets are bound on the port asked
(``--port 0``: a free one). The laser's values follow the environments'
rules (``SimSettings``: B >= 0 and the model's bounds, noise finite and
>= 0); a port outside 1024..65535, a repeater port equal to the port, or
a port in use (TCP or UDP: caproto would serve TCP on another port and
share the UDP one with the other server) is refused before anything is
bound. ``--laser FILE`` simulates a laser file's laser (``python -m
temporl_jax calibrate``): its shaped spectrum, B (unless ``--b-integral``)
and compressor, as ``temporl_jax.make(..., laser=FILE)`` builds them; a
file that is not one is refused in one line. Exit status: 0 after
``--lifetime``, 2 bad input (one line), 130 / 143 on SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import sys
import time

import numpy as np

from temporl_jax.runtime.arguments import ArgumentParser, UsageError

__all__ = ["loopback_environment", "make_ioc", "main"]

N_FROG = 64 * 64


def loopback_environment(server_port: int, repeater_port: int | None = None) -> dict:
    """The EPICS variables that keep Channel Access on 127.0.0.1 for a server on ``server_port``
    (UDP name search and TCP) and beacons/repeater on ``repeater_port`` (default server_port + 1)."""
    for name, p in (("server_port", server_port), ("repeater_port", repeater_port)):
        if p is not None and (isinstance(p, bool) or not isinstance(p, int) or not 1024 <= p <= 65535):
            raise ValueError(f"{name} must be an integer port in 1024..65535, got {p!r}")
    rep = server_port + 1 if repeater_port is None else repeater_port
    return {
        "EPICS_CA_AUTO_ADDR_LIST": "NO", "EPICS_CA_ADDR_LIST": "127.0.0.1",
        "EPICS_CA_SERVER_PORT": str(server_port), "EPICS_CA_REPEATER_PORT": str(rep),
        "EPICS_CAS_SERVER_PORT": str(server_port), "EPICS_CAS_INTF_ADDR_LIST": "127.0.0.1",
        "EPICS_CAS_AUTO_BEACON_ADDR_LIST": "NO", "EPICS_CAS_BEACON_ADDR_LIST": "127.0.0.1",
        "EPICS_CAS_BEACON_PORT": str(rep), "EPICS_CA_MAX_ARRAY_BYTES": str(4 * N_FROG + 4096),
    }


def _check_loopback_server():
    import caproto as ca

    intf = ca.get_server_address_list()
    beacons = ca.get_beacon_address_list()
    bad = [a for a in intf if a != "127.0.0.1"] + [h for h, _ in beacons if not h.startswith("127.")]
    if bad:
        raise UsageError(f"the simulated laser serves on 127.0.0.1 only; the environment names {bad}")


async def _set_knob(ioc, i, value):
    wanted = ioc.sim.knobs()
    wanted[i] = float(value)
    ioc.sim.set_knobs(wanted)  # a DeviceError refuses the put
    await (ioc.gdd_rbv, ioc.tod_rbv, ioc.fod_rbv)[i].write(float(ioc.sim.knobs()[i]))
    return float(value)


async def _shoot(ioc):
    """One shot of the simulator, its reading posted (after the injected delay), the counter last."""
    async with ioc.lock:
        reading = await asyncio.get_running_loop().run_in_executor(None, ioc.sim.measure)
        if ioc.delay_s > 0:
            await asyncio.sleep(ioc.delay_s)
        ts = reading.t_device
        await ioc.fwhm.write(reading.fwhm_ps, timestamp=ts)
        await ioc.x.write(reading.x, timestamp=ts)
        await ioc.peak.write(reading.peak_intensity, timestamp=ts)
        if reading.frog is not None:
            await ioc.frog.write(np.asarray(reading.frog, np.float32).reshape(-1).tolist(), timestamp=ts)
        await ioc.shot_knobs.write(list(reading.knobs_ps), timestamp=ts)
        await ioc.shot_time.write(ts, timestamp=ts)
        await ioc.sim_x_true.write(ioc.sim.true_x[-1], timestamp=ts)
        await ioc.shot.write(reading.shot, timestamp=ts)  # last: a client sees the counter move after all


def make_ioc(prefix: str, sim, *, rate_hz: float = 0.0):
    """A caproto PVGroup serving ``sim`` (a SimLaser) under ``prefix``."""
    from caproto import ChannelType
    from caproto.server import PVGroup, pvproperty

    from temporl_jax.controllers.protocol import HIGH_PS, LOW_PS

    def knob(i, name, unit):
        return pvproperty(name=f"{name}_SP", value=float(sim.knobs()[i]), dtype=float, precision=6, units=unit,
                          lower_ctrl_limit=float(LOW_PS[i]), upper_ctrl_limit=float(HIGH_PS[i]))

    def readback(i, name, unit):
        return pvproperty(name=f"{name}_RBV", value=float(sim.knobs()[i]), dtype=float, precision=6, units=unit,
                          read_only=True)

    class LaserIOC(PVGroup):
        gdd_sp, tod_sp, fod_sp = knob(0, "GDD", "ps^2"), knob(1, "TOD", "ps^3"), knob(2, "FOD", "ps^4")
        gdd_rbv, tod_rbv, fod_rbv = readback(0, "GDD", "ps^2"), readback(1, "TOD", "ps^3"), readback(2, "FOD", "ps^4")
        fire = pvproperty(name="FIRE", value=0, dtype=int)
        shot = pvproperty(name="SHOT", value=0, dtype=int, read_only=True)
        fwhm = pvproperty(name="FWHM", value=float("nan"), dtype=float, units="ps", read_only=True)
        x = pvproperty(name="X", value=float("nan"), dtype=float, read_only=True)
        peak = pvproperty(name="PEAK", value=float("nan"), dtype=float, units="W/m^2", read_only=True)
        frog = pvproperty(name="FROG", value=[0.0] * N_FROG, dtype=ChannelType.FLOAT, max_length=N_FROG,
                          read_only=True)
        shot_knobs = pvproperty(name="SHOT_KNOBS", value=[float("nan")] * 3, dtype=float, max_length=3,
                                read_only=True)
        shot_time = pvproperty(name="SHOT_TIME", value=0.0, dtype=float, units="s", read_only=True)
        sim_nan = pvproperty(name="SIM:NAN", value=0, dtype=int)
        sim_delay = pvproperty(name="SIM:DELAY", value=0.0, dtype=float, units="s")
        sim_x_true = pvproperty(name="SIM:X_TRUE", value=float("nan"), dtype=float, read_only=True)

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.sim = sim
            self.lock = asyncio.Lock()
            self.delay_s = 0.0

        @gdd_sp.putter
        async def gdd_sp(self, instance, value):
            return await _set_knob(self, 0, value)

        @tod_sp.putter
        async def tod_sp(self, instance, value):
            return await _set_knob(self, 1, value)

        @fod_sp.putter
        async def fod_sp(self, instance, value):
            return await _set_knob(self, 2, value)

        @fire.putter
        async def fire(self, instance, value):
            if int(value) == 1:
                await _shoot(self)
            return 0

        @sim_nan.putter
        async def sim_nan(self, instance, value):
            self.sim.inject(nan_shots=int(value))
            return int(value)

        @sim_delay.putter
        async def sim_delay(self, instance, value):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"SIM:DELAY must be >= 0 s, got {value}")
            self.delay_s = float(value)
            return float(value)

        @shot.startup
        async def shot(self, instance, async_lib):
            while rate_hz > 0 and self.sim.shot_count() < self.sim.settings.max_shots:
                await asyncio.sleep(1.0 / rate_hz)
                await _shoot(self)

    return LaserIOC(prefix=prefix)


def _parser():
    ap = ArgumentParser(prog="python -m temporl_jax.control.sim", description=__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--prefix", default="TEMPORL:", help="PV name prefix (default TEMPORL:)")
    ap.add_argument("--port", type=int, default=5090, help="Channel Access server port on 127.0.0.1 (default 5090)")
    ap.add_argument("--repeater-port", type=int, default=None, help="beacon/repeater port (default port + 1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--laser", metavar="LASER.json", default=None,
                    help="a laser file (python -m temporl_jax calibrate): its spectrum, B and compressor")
    ap.add_argument("--b-integral", type=float, default=None, help="B at shot 0, rad (default 2, or the --laser's)")
    ap.add_argument("--drift", default="none", help="none, random_walk or ramp (temporl_jax.laser.drift)")
    ap.add_argument("--drift-scale", type=float, nargs=4, default=(0.0, 0.0, 0.0, 0.0),
                    metavar=("B", "GDD", "TOD", "FOD"), help="per shot (random walk) or in all (ramp)")
    ap.add_argument("--noise", type=float, default=0.0, help="relative noise of FWHM and x (e.g. 0.02)")
    ap.add_argument("--frog", action="store_true", help="serve an SHG-FROG trace with every shot")
    ap.add_argument("--peak-counts", type=float, default=0.0, help="FROG camera counts at the maximum (0: noiseless)")
    ap.add_argument("--start", type=float, nargs=3, default=None, metavar=("GDD", "TOD", "FOD"),
                    help="the stretcher at power-on, ps^2 ps^3 ps^4 (default: the centre)")
    ap.add_argument("--max-shots", type=int, default=10_000)
    ap.add_argument("--rate", type=float, default=0.0, help="free-running at this many shots per second (0: on FIRE)")
    ap.add_argument("--lifetime", type=float, default=None, help="exit after this many seconds")
    return ap


def _port_free(port: int) -> str | None:
    """None if ``port`` on 127.0.0.1 is free for TCP and UDP alike, else what holds it. TCP is
    bound as a server binds it (SO_REUSEADDR: only a listening socket holds it); UDP without
    SO_REUSEADDR: caproto's UDP sockets share a port (SO_REUSEPORT), so a second simulator would
    answer half of the name searches as another laser."""
    for kind, name in ((socket.SOCK_STREAM, "TCP"), (socket.SOCK_DGRAM, "UDP")):
        with socket.socket(socket.AF_INET, kind) as probe:
            if kind == socket.SOCK_STREAM:  # as a server binds: the TIME_WAIT of a killed one's clients is no holder
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(("127.0.0.1", port))
            except OSError as e:
                return f"{name} port {port} on 127.0.0.1 is in use ({e.strerror})"
    return None


def _free_port(avoid=()) -> int:
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        if port not in avoid and port >= 1024 and _port_free(port) is None:
            return port
    raise UsageError("no free port on 127.0.0.1 found in 100 tries")


def _check_args(args):
    """Ports, rate and lifetime (the laser's own values are SimSettings'); UsageError naming the option."""
    import math

    for opt, port in (("--port", args.port), ("--repeater-port", args.repeater_port)):
        if port is not None and port != 0 and not 1024 <= port <= 65535:
            raise UsageError(f"{opt} must be a port in 1024..65535 (or 0: a free one), got {port}")
    if args.port == 0:
        args.port = _free_port()
    if args.repeater_port == 0 or (args.repeater_port is None and args.port == 65535):
        args.repeater_port = _free_port(avoid=(args.port,))
    rep = args.port + 1 if args.repeater_port is None else args.repeater_port
    if rep == args.port:
        raise UsageError(f"--repeater-port must differ from --port (both {args.port})")
    if not (math.isfinite(args.rate) and args.rate >= 0):
        raise UsageError(f"--rate must be 0 (fire on FIRE) or a finite number of shots per second > 0, got {args.rate}")
    if args.lifetime is not None and not (math.isfinite(args.lifetime) and args.lifetime > 0):
        raise UsageError(f"--lifetime must be a finite number of seconds > 0, got {args.lifetime}")
    held = _port_free(args.port)
    if held:
        raise UsageError(f"--port {args.port}: {held}; another server (perhaps another simulator) serves there: "
                         "stop it or give another --port")


def main(argv=None) -> int:
    """Exit status: 0 after --lifetime, 2 bad input (one line), 130 / 143 on SIGINT / SIGTERM."""
    from temporl_jax.runtime.exits import run_command

    return run_command(_usage_errors, argv)


def _usage_errors(argv) -> int:
    try:
        return _main(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        return 2


def _main(argv) -> int:
    args = _parser().parse_args(argv)
    _check_args(args)
    from temporl_jax.runtime.cpu import configure_cpu

    configure_cpu()
    sim, env = _sim_laser(args)
    os.environ.update(env)
    _check_loopback_server()
    sim.warm_up()
    ioc = make_ioc(args.prefix, sim, rate_hz=args.rate)
    t0 = time.time()
    code = _serve(ioc, args)
    print(f"served {sim.shot_count()} shots in {time.time() - t0:.1f} s", file=sys.stderr, flush=True)
    return code


def _sim_laser(args):
    """The SimLaser the options describe (not warmed up) and the loopback environment; UsageError naming the
    option (a --laser file that is not one: its LaserFileError, one line)."""
    from temporl_jax.control.simlaser import SimLaser, SimPhysics, SimSettings, option_error

    physics, laser = None, {}
    if args.laser is not None:
        from temporl_jax.envs.registry import make

        try:
            params = make("TempoRL-MDP2", laser=args.laser)[1]
        except ValueError as e:  # LaserFileError names the file and the key
            raise UsageError(f"--laser {args.laser}: {e}") from None
        physics = SimPhysics(params.model)
        laser = {"b_integral": float(params.laser.b_integral), "compressor_ps": tuple(
            float(getattr(params.laser, k)) for k in ("compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4"))}
    b = args.b_integral if args.b_integral is not None else laser.get("b_integral", 2.0)
    try:  # every value checked before anything is bound or set
        settings = SimSettings(seed=args.seed, b_integral=b, drift=args.drift, drift_scale=tuple(args.drift_scale),
                               noise_rel=args.noise, frog=args.frog, peak_counts=args.peak_counts,
                               start_ps=None if args.start is None else tuple(args.start), max_shots=args.max_shots,
                               **({"compressor_ps": laser["compressor_ps"]} if laser else {}))
        env = loopback_environment(args.port, args.repeater_port)
    except ValueError as e:
        raise UsageError(option_error(e)) from None
    return SimLaser(settings, physics), env


class _Stop(Exception):
    def __init__(self, code: int, message: str = ""):
        super().__init__(message)
        self.code = code


def _serve(ioc, args) -> int:
    """Serve until --lifetime, a signal or a port taken meanwhile (a race with another server)."""
    import signal

    from caproto.asyncio.server import Context

    async def serve():
        loop = asyncio.get_running_loop()
        stopped = loop.create_future()
        for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
            loop.add_signal_handler(sig, lambda c=code: stopped.done() or stopped.set_result(c))
        ctx = Context(ioc.pvdb, ["127.0.0.1"])

        async def ready(async_lib):
            await asyncio.sleep(0.2)  # the startup hooks run once the sockets are bound
            if ctx.port != args.port or "127.0.0.1" not in ctx.udp_socks:
                stopped.done() or stopped.set_exception(_Stop(2, f"--port {args.port}: taken while starting (the "
                                                             f"server got TCP port {ctx.port}): give another --port"))
                return
            print(f"READY {args.prefix} port={args.port}", flush=True)

        server = asyncio.ensure_future(ctx.run(startup_hook=ready))
        waits = [server, stopped] + ([asyncio.ensure_future(asyncio.sleep(args.lifetime))] if args.lifetime else [])
        done, _ = await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        server.cancel()
        for w in waits:
            if w is not server and not w.done():
                w.cancel()
        if stopped in done:
            return stopped.result()
        if server in done and server.exception() is not None:
            raise _Stop(2, f"the server stopped: {type(server.exception()).__name__}: {server.exception()}")
        print(f"lifetime of {args.lifetime:g} s over: exiting", file=sys.stderr, flush=True)
        return 0

    # Beacons go to 127.0.0.1:<repeater port>; caproto's beacon socket is connected, so with no one
    # listening every beacon comes back refused and is logged as an error: listen (and drop them) here.
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sink.bind(("127.0.0.1", int(os.environ["EPICS_CAS_BEACON_PORT"])))
    except OSError:  # a repeater already listens there
        sink.close()
    try:
        return asyncio.run(serve())
    except _Stop as e:
        if str(e):
            print(f"error: {e}", file=sys.stderr, flush=True)
        return e.code
    finally:
        sink.close()


if __name__ == "__main__":
    raise SystemExit(main())
