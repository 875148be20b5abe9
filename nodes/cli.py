"""The ``fremen-nav`` command line.

Subcommands: ``up`` (router + all nodes), ``node`` (one node), ``status`` (the live
nodes), ``record`` (the recorder), ``replay`` (a recorded session), ``demo``, ``map``
(import / predict / info), ``bench``, ``experiment`` (door / carmen / localisation /
navigation / anomaly), ``report`` and ``import`` (carmen, rosbag).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from fremen.storage import StorageError
from nodes.runtime import registry
from nodes.runtime.config import ConfigError, load_stack
from nodes.runtime.lifeline import die_with_parent


def cmd_up(args: argparse.Namespace) -> int:
    from nodes.runtime.launcher import Launcher
    from nodes.runtime.node import setup_logging

    die_with_parent()
    launcher = Launcher(args.config, with_router=not args.no_router)
    setup_logging(launcher.stack.log_level)
    launcher.run()
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from nodes.runtime.launcher import run_router
    from nodes.runtime.node import setup_logging

    setup_logging(load_stack(args.config).log_level)
    run_router(args.config)
    return 0


def cmd_secure_init(args: argparse.Namespace) -> int:
    from nodes.runtime import security

    out = Path(args.dir)
    users = sorted(registry.NODES) + list(security.OUTSIDE_USERS)
    security.write_users(out / "users.txt", users)
    print(f"wrote {out / 'users.txt'}: a password for each of {', '.join(users)}")
    if not args.no_tls:
        hosts = tuple(args.host or ("localhost", "127.0.0.1"))
        paths = security.make_certificates(out, hosts)
        print(f"wrote the CA {paths['ca']} and the router's certificate "
              f"{paths['router_certificate']} for {', '.join(hosts)}")
    return 0


def cmd_node(args: argparse.Namespace) -> int:
    from nodes.runtime.node import setup_logging

    die_with_parent()
    stack = load_stack(args.config)
    setup_logging(stack.log_level)
    if args.name not in registry.NODES:
        print(f"fremen-nav: no built-in node {args.name!r} "
              f"(built-in: {', '.join(registry.NODES)})", file=sys.stderr)
        return 2
    registry.validate_node_config(stack, args.name)
    registry.resolve(stack, args.name).run_function()(stack, args.name)
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    import zenoh

    from nodes.runtime.config import ZenohConfig
    from nodes.runtime.node import zenoh_config
    from nodes.tools.status import collect

    ns = args.ns
    expected = list(_key_list(args.expect) or ())
    zc = ZenohConfig()
    if args.config:
        stack = load_stack(args.config)
        ns = ns or stack.namespace
        zc = stack.zenoh
        if args.expect is None:
            expected = [n for n in stack.nodes if stack.node_entry(n).enabled]
    connect = (args.connect,) if args.connect else zc.endpoints() or ("tcp/127.0.0.1:7447",)
    session = zenoh.open(zenoh_config(zc, mode="client", connect=connect, listen=()))
    try:
        report = collect(session, ns or "robot", args.window, tuple(expected))
    finally:
        session.close()
    print(json.dumps(report.as_json(), indent=1) if args.json else report.text())
    return 0 if report.ok else 1


def cmd_record(args: argparse.Namespace) -> int:
    import dataclasses

    from nodes.recorder import RecorderNode, RecorderNodeConfig
    from nodes.runtime.node import setup_logging

    stack = load_stack(args.config)
    setup_logging(stack.log_level)
    cfg = stack.node_config("recorder", RecorderNodeConfig)
    changes: dict[str, Any] = {}
    if args.rrd is not None:
        changes["rrd_path"] = args.rrd or None
    if args.viewer is not None:
        changes["viewer"] = args.viewer
    try:
        cfg = dataclasses.replace(cfg, **changes)
    except ValueError as exc:
        raise ConfigError(f"{args.config}: nodes.recorder: {exc}") from None
    RecorderNode(stack, cfg).spin()
    return 0


def _key_list(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(k for k in (p.strip() for p in text.split(",")) if k)


def cmd_replay(args: argparse.Namespace) -> int:
    import os
    import signal

    # rerun's reader warns on stderr about a truncated file; the replay says so itself.
    os.environ.setdefault("RUST_LOG", "error")
    from nodes.recording.playback import Player, ReplayOptions
    from nodes.tools.replay import run_replay

    opts = ReplayOptions(keys=_key_list(args.keys), exclude=_key_list(args.exclude) or (),
                         rate=args.rate, fast=args.fast, start_delay_s=args.start_delay,
                         clock="none" if args.no_clock else "auto", clock_hz=args.clock_hz,
                         sync=_key_list(args.sync) or (), sync_timeout_s=args.sync_timeout)

    def on_ready(player: Player) -> None:
        signal.signal(signal.SIGINT, lambda *_: player.stop())
        signal.signal(signal.SIGTERM, lambda *_: player.stop())

    result = run_replay(args.file, opts, listen=args.listen, connect=args.connect,
                        allow_truncated=args.allow_truncated, on_ready=on_ready)
    print(result.text())
    return 0


def cmd_drift(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("RUST_LOG", "error")  # the reader's own truncation warning
    from nodes.tools.drift import main as drift_main

    return drift_main(args.file, args.leg_m, args.json, allow_truncated=args.allow_truncated)


def cmd_demo(args: argparse.Namespace) -> int:
    from nodes.apps.demo import DemoConfig, parse_failure, run_demo

    faults = tuple(parse_failure(f) for f in args.inject_failure)
    return run_demo(DemoConfig(out=Path(args.out), days=args.days,
                               patrols_per_day=args.patrols_per_day, seed=args.seed,
                               real_time_factor=args.rtf, listen=args.listen,
                               inject_failure=faults))


def cmd_soak(args: argparse.Namespace) -> int:
    from nodes.apps.soak import SoakConfig, run_soak

    return run_soak(SoakConfig(out=Path(args.out), days=args.days,
                               patrols_per_day=args.patrols_per_day, seed=args.seed,
                               real_time_factor=args.rtf,
                               sample_period_s=args.sample_period_s,
                               warm_patrols=args.warm_patrols))


def cmd_map_import(args: argparse.Namespace) -> int:
    from fremen import mapio
    from fremen.grid import FremenGrid
    from nodes.runtime.timebase import parse_time

    cells, meta = mapio.load_map_yaml(args.map_yaml)
    grid = FremenGrid(cells.shape, meta.resolution_m, meta.origin, order=args.order)
    t = parse_time(args.time, args.utc_offset_s) if args.time else _now()
    grid.integrate(cells, t)
    grid.save(args.out)
    print(f"imported {args.map_yaml} ({cells.shape[1]}x{cells.shape[0]} cells, "
          f"{meta.resolution_m} m) into {args.out}")
    return 0


def _now() -> float:
    import time

    return time.time()


def cmd_map_predict(args: argparse.Namespace) -> int:
    from fremen import mapio
    from fremen.grid import FremenGrid
    from nodes.runtime.timebase import parse_time

    grid = FremenGrid.load(args.grid)
    t = parse_time(args.at, args.utc_offset_s)
    p = grid.predict(t, order=args.order, model=args.model)
    out = Path(args.out)
    if out.suffix.lower() == ".png":
        mapio.save_probability_png(p, out)
    elif out.suffix.lower() in (".yaml", ".yml"):
        # free_thresh 0.196 (ROS 1's default) keeps map_saver's unknown grey (205) unknown
        # on reload; Nav2's 0.25 would turn it into free space.
        meta = mapio.MapMeta(resolution_m=grid.resolution_m, origin=grid.origin, free_thresh=0.196)
        mapio.save_map_yaml(mapio.probabilities_to_occupancy(p), meta, out, mode=args.mode)
    else:
        print("fremen-nav: --out must end in .png or .yaml", file=sys.stderr)
        return 2
    print(f"wrote the {args.model} prediction for {args.at} to {out}")
    return 0


def cmd_map_from_sim(args: argparse.Namespace) -> int:
    from fremen import mapio
    from nodes.runtime.timebase import parse_time
    from nodes.runtime.worldfile import load_world

    world = load_world(args.world)
    t = parse_time(args.at, world.utc_offset_s) if args.at else world.start_time_s
    origin, shape = world.grid_geometry(args.resolution, margin_m=args.margin)
    if args.floor_plan:
        cells = world.floor_plan(args.resolution, origin, shape)
    else:
        cells = world.rasterise(t, args.resolution, origin, shape)
    # free_thresh 0.196 keeps the outside of the building (unknown) unknown on reload.
    meta = mapio.MapMeta(resolution_m=args.resolution, origin=(origin[0], origin[1], 0.0),
                         free_thresh=0.196)
    mapio.save_map_yaml(cells, meta, args.out)
    what = "floor plan" if args.floor_plan else f"ground truth at {t:.0f}"
    print(f"wrote the simulated world's {what} ({shape[1]}x{shape[0]} cells) to {args.out}")
    return 0


def cmd_map_info(args: argparse.Namespace) -> int:
    from datetime import UTC, datetime

    from fremen.grid import FremenGrid

    info = FremenGrid.load(args.grid).info()
    d = info.__dict__.copy()
    for k in ("first_time_s", "last_time_s"):
        if d[k] is not None:
            d[k.replace("_s", "_utc")] = datetime.fromtimestamp(d[k], UTC).isoformat()
    d["periods_h"] = [round(p / 3600, 3) for p in d.pop("periods_s")]
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        for k, v in d.items():
            print(f"{k:>16}: {v}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "sim":
        from nodes.bench import sim as bench_sim

        return bench_sim.main(args.json, quick=args.quick)
    if args.what == "planner":
        from nodes.bench import planner as bench_planner

        return bench_planner.main(args.map, args.json, quick=args.quick)
    if args.what == "stack":
        from nodes.bench import stack as bench_stack

        return bench_stack.main(args.json, quick=args.quick)
    if args.what == "recorder":
        from nodes.bench import recorder as bench_recorder

        return bench_recorder.main(args.json, quick=args.quick)
    if args.what in ("localiser", "mapper"):
        from nodes.bench import localiser as bench_localiser

        return bench_localiser.main(args.what, args.json, quick=args.quick)
    if args.what == "fuzz":
        from nodes.bench import fuzz as bench_fuzz

        return bench_fuzz.main(args.json, quick=args.quick)
    from nodes.bench import fremen as bench

    return bench.main(args.what, args.json, quick=args.quick)


def cmd_experiment(args: argparse.Namespace) -> int:
    if args.what == "door":
        from nodes.experiments import door

        return door.main(args.data, args.json, args.plot, quick=args.quick, seed=args.seed)
    if args.what == "carmen":
        from nodes.experiments import carmen

        return carmen.main(args.log, args.json, args.plot, quick=args.quick, seed=args.seed)
    if args.what == "localisation":
        from nodes.experiments import localisation

        return localisation.main(args.json, args.plot, quick=args.quick, seed=args.seed)
    if args.what == "navigation":
        from nodes.experiments import navigation

        return navigation.main(args.json, args.plot, quick=args.quick, seed=args.seed)
    if args.what == "anomaly":
        from nodes.experiments import anomaly

        return anomaly.main(args.json, args.plot, quick=args.quick, seed=args.seed)
    if args.what == "livecheck":
        from nodes.experiments import livecheck

        return livecheck.main(args.json, seed=args.seed, rtf=args.rtf)
    return 2


def cmd_report(args: argparse.Namespace) -> int:
    from nodes.experiments import report

    return report.main(args.out, quick=args.quick, seed=args.seed, data=args.data,
                       log=args.log)


def cmd_experiment_sim_localisation(args: argparse.Namespace) -> int:
    from nodes.experiments import sim_localisation as localisation_sim

    return localisation_sim.main(args.trials, args.seed, args.json, quick=args.quick)


def cmd_import_rosbag(args: argparse.Namespace) -> int:
    from nodes.tools.rosbag import import_rosbag, parse_mapping

    summary = import_rosbag(args.bag, args.out, ns=args.ns, mapping=parse_mapping(args.map),
                            odom_frame=args.odom_frame, base_frame=args.base_frame,
                            robot=args.robot, overwrite=args.force)
    print(summary.text())
    return 0


def cmd_import_carmen(args: argparse.Namespace) -> int:
    from nodes.tools.carmen import import_carmen

    summary = import_carmen(args.log, args.out, ns=args.ns, odometry=args.odometry,
                            seed=args.seed, max_range_m=args.max_range,
                            time_offset_s=args.time_offset, storage=args.storage,
                            overwrite=args.force)
    print(summary.text())
    return 0


def _experiment_options(p: argparse.ArgumentParser, quick_help: str) -> None:
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    p.add_argument("--plot", default=None, help="write a PNG plot to this file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help=quick_help)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fremen-nav", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    up = sub.add_parser("up", help="start the embedded router and the configured nodes")
    up.add_argument("config")
    up.add_argument("--no-router", action="store_true", help="use an already running router")
    up.set_defaults(func=cmd_up)

    rt = sub.add_parser("router", help="run only the stack's Zenoh router (its security "
                        "included); start the nodes with 'up --no-router'")
    rt.add_argument("config")
    rt.set_defaults(func=cmd_router)

    sec = sub.add_parser("secure", help="credentials for a secure stack").add_subparsers(
        dest="secure_cmd", required=True)
    si = sec.add_parser("init", help="a users file (a random password per node and outside "
                        "user) and a CA and router certificate for TLS")
    si.add_argument("dir")
    si.add_argument("--host", action="append", default=None,
                    help="a name or address the router's certificate is for (repeatable; "
                    "default localhost and 127.0.0.1)")
    si.add_argument("--no-tls", action="store_true", help="no certificates")
    si.set_defaults(func=cmd_secure_init)

    node = sub.add_parser("node", help="run one node")
    node.add_argument("name")
    node.add_argument("--config", required=True)
    node.set_defaults(func=cmd_node)

    st = sub.add_parser("status", help="the live nodes with their keys, message rates and "
                        "last error; exits 1 when an expected node is missing")
    st.add_argument("--config", default=None, help="a stack config: its namespace, router "
                    "and enabled nodes (the expected ones unless --expect)")
    st.add_argument("--connect", default=None, help="the router's endpoint "
                    "(default: the config's, else tcp/127.0.0.1:7447)")
    st.add_argument("--ns", default=None, help="the namespace (default: the config's, else robot)")
    st.add_argument("--expect", default=None, help="comma-separated node names that must be alive")
    st.add_argument("--window", type=float, default=2.0, help="seconds to measure rates over")
    st.add_argument("--json", action="store_true", help="print the report as JSON")
    st.set_defaults(func=cmd_status)

    rec = sub.add_parser("record", help="run the recorder: everything on {ns}/** into rerun")
    rec.add_argument("config")
    rec.add_argument("--rrd", default=None, help="the .rrd to write (overrides "
                     "nodes.recorder.rrd_path; '' for none)")
    rec.add_argument("--viewer", choices=["none", "serve", "spawn", "auto"], default=None)
    rec.set_defaults(func=cmd_record)

    rp = sub.add_parser("replay", help="publish a recorded session (.rrd) again, like rosbag play")
    rp.add_argument("file")
    rp.add_argument("--keys", default=None, help="replay only these keys (comma-separated; "
                    "full keys or suffixes of the recording's namespace)")
    rp.add_argument("--exclude", default=None, help="leave these keys out")
    speed = rp.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="session seconds per wall second")
    speed.add_argument("--fast", action="store_true", help="as fast as the subscribers take it")
    where = rp.add_mutually_exclusive_group()
    where.add_argument("--listen", default=None, help="open an embedded router on this endpoint")
    where.add_argument("--connect", default=None,
                       help="join the router at this endpoint (default tcp/127.0.0.1:7447)")
    rp.add_argument("--start-delay", type=float, default=1.0,
                    help="wait at most this long (s) for subscribers before the first message")
    rp.add_argument("--sync", default=None, help="lockstep on these (not replayed) keys: wait "
                    "for the live node's output wherever the recording has one")
    rp.add_argument("--sync-timeout", type=float, default=0.1,
                    help="the longest wait for one lockstep message (s)")
    rp.add_argument("--no-clock", action="store_true", help="do not publish {ns}/clock")
    rp.add_argument("--clock-hz", type=float, default=100.0,
                    help="rate of the synthetic clock when the recording has none")
    rp.add_argument("--allow-truncated", action="store_true",
                    help="replay a recording whose writer did not finish, up to the cut")
    rp.set_defaults(func=cmd_replay)

    dr = sub.add_parser("drift", help="a recorded session's localisation against its "
                        "odometry over straight legs (does the filter follow the odometry?)")
    dr.add_argument("file", help="the session (.rrd) with ground truth, poses and odometry")
    dr.add_argument("--leg-m", type=float, default=10.0, help="a leg's length (m)")
    dr.add_argument("--json", default=None, help="write the figures and the legs here")
    dr.add_argument("--allow-truncated", action="store_true",
                    help="read a recording whose writer did not finish, up to the cut")
    dr.set_defaults(func=cmd_drift)

    demo = sub.add_parser("demo", help="the live loop in simulation over simulated days "
                          "(every node its own process, embedded router, no robot)")
    demo.add_argument("--out", default="out/demo")
    demo.add_argument("--days", type=int, default=7)
    demo.add_argument("--patrols-per-day", type=int, default=4)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--rtf", type=float, default=12.0,
                      help="the real-time factor the simulator aims at (the achieved one "
                      "is measured and reported)")
    demo.add_argument("--listen", default=None, metavar="ENDPOINT",
                      help="the embedded router's endpoint, e.g. tcp/127.0.0.1:7447, so that "
                      "an outside Zenoh client can watch (default: a free loopback port)")
    demo.add_argument("--inject-failure", action="append", default=[], metavar="PATROL",
                      help="build this patrol's map at a knocked pose (N, or "
                      "N:dx_m,dy_m,dyaw_deg; default 0.5 m and 10 deg); repeatable")
    demo.set_defaults(func=cmd_demo)

    soak = sub.add_parser("soak", help="the demo's stack for days of simulated time: memory "
                          "per node, patrols, drops and stalls (a table and soak.json)")
    soak.add_argument("--out", default="out/soak")
    soak.add_argument("--days", type=int, default=30,
                      help="at least 2: memory is compared between the first day and the last")
    soak.add_argument("--patrols-per-day", type=int, default=4)
    soak.add_argument("--seed", type=int, default=0)
    soak.add_argument("--rtf", type=float, default=12.0)
    soak.add_argument("--sample-period-s", type=float, default=5.0,
                      help="wall seconds between two rounds of node stats")
    soak.add_argument("--warm-patrols", type=int, default=3,
                      help="count stalls from the end of this many patrols")
    soak.set_defaults(func=cmd_soak)

    mp = sub.add_parser("map", help="FreMEn grid files").add_subparsers(dest="map_cmd", required=True)
    imp = mp.add_parser("import", help="seed a grid from a ROS map_server PGM+YAML")
    imp.add_argument("map_yaml")
    imp.add_argument("--out", required=True)
    imp.add_argument("--time", help="the map's time (ISO 8601 or Unix s); default now")
    imp.add_argument("--order", type=int, default=2)
    imp.add_argument("--utc-offset-s", type=float, default=0.0,
                     help="the robot's time zone, east of UTC, for a naive --time")
    imp.set_defaults(func=cmd_map_import)
    pr = mp.add_parser("predict", help="write the map predicted for a time")
    pr.add_argument("grid")
    pr.add_argument("--at", required=True, help="ISO 8601 time or Unix seconds")
    pr.add_argument("--out", required=True, help=".png or .yaml")
    pr.add_argument("--model", choices=["fremen", "averaged", "static"], default="fremen")
    pr.add_argument("--order", type=int, default=None)
    pr.add_argument("--mode", choices=["trinary", "scale", "raw"], default="trinary")
    pr.add_argument("--utc-offset-s", type=float, default=0.0,
                    help="the robot's time zone, east of UTC, for a naive --at")
    pr.set_defaults(func=cmd_map_predict)
    fs = mp.add_parser("from-sim", help="rasterise the simulated world's ground truth "
                       "into a map_server PGM+YAML (a seed map for simulation)")
    fs.add_argument("--out", required=True, help="the .yaml to write")
    fs.add_argument("--at", default=None, help="ISO 8601 or Unix s; default the world's start")
    fs.add_argument("--world", default=None, help="world file; default configs/office.yaml")
    fs.add_argument("--resolution", type=float, default=0.05)
    fs.add_argument("--margin", type=float, default=1.0, help="metres around the building")
    fs.add_argument("--floor-plan", action="store_true",
                    help="write the building's plan instead: walls and fixed furniture, "
                    "every door leaf and cupboard front unknown (the mapper's anchor)")
    fs.set_defaults(func=cmd_map_from_sim)
    info = mp.add_parser("info", help="summarise a grid file")
    info.add_argument("grid")
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=cmd_map_info)

    bench = sub.add_parser("bench", help="performance figures (a table and JSON)")
    bench.add_argument("what", choices=["fremen", "sim", "localiser", "mapper", "planner",
                                        "stack", "fuzz", "recorder"])
    bench.add_argument("--map", default=None, help="planner: a ROS map_server YAML to use")
    bench.add_argument("--json", default=None)
    bench.add_argument("--quick", action="store_true", help="smaller set-up, for smoke tests")
    bench.set_defaults(func=cmd_bench)

    exp = sub.add_parser("experiment", help="reproduce the paper's experiments")
    exps = exp.add_subparsers(dest="what", required=True)
    door = exps.add_parser("door", help="the door-state prediction benchmark")
    door.add_argument("--data", required=True, help="training_data.txt and test_*_K.txt pairs")
    _experiment_options(door, "smaller candidate grids, for CI (<= 60 s)")
    door.set_defaults(func=cmd_experiment)
    carmen = exps.add_parser("carmen", help="localiser and bootstrap-mapper accuracy on a "
                             "CARMEN log with corrected poses")
    carmen.add_argument("log")
    _experiment_options(carmen, "the revisit split, 4 global starts, one bootstrap run (<= 60 s)")
    carmen.set_defaults(func=cmd_experiment)
    loc = exps.add_parser("localisation", help="localisation error vs laser range on the "
                          "static, averaged and predicted maps (Fig. 6)")
    _experiment_options(loc, "one training day, two passes, three ranges (<= 60 s)")
    loc.set_defaults(func=cmd_experiment)
    nav = exps.add_parser("navigation", help="patrol speed and recoveries on the static and "
                          "the predicted map (Table I)")
    _experiment_options(nav, "one training day, two patrols per condition (<= 60 s)")
    nav.set_defaults(func=cmd_experiment)
    ano = exps.add_parser("anomaly", help="the gate over 100 patrols with a mapping failure "
                          "and a lasting change, and the score's ROC (Fig. 7)")
    _experiment_options(ano, "8 patrols, failure at 3, change at 5 (<= 60 s)")
    ano.set_defaults(func=cmd_experiment)
    live = exps.add_parser("livecheck", help="the in-process stack of the experiments "
                           "against the live one (fremen-nav demo, one day)")
    live.add_argument("--json", default=None)
    live.add_argument("--seed", type=int, default=0)
    live.add_argument("--rtf", type=float, default=4.0,
                      help="the live demo's real-time factor (default 4)")
    live.set_defaults(func=cmd_experiment)
    simloc = exps.add_parser("sim-localisation", help="localiser and patrol-mapper accuracy "
                             "in the simulated office (tracking, global, kidnapping, patrol map)")
    simloc.add_argument("--trials", type=int, default=10)
    simloc.add_argument("--seed", type=int, default=0)
    simloc.add_argument("--json", default=None)
    simloc.add_argument("--quick", action="store_true", help="short patrol, 3 trials (smoke test)")
    simloc.set_defaults(func=cmd_experiment_sim_localisation)

    rep = sub.add_parser("report", help="run every experiment and write out/report.md "
                         "with the tables beside the paper's, the plots, seeds and commands")
    rep.add_argument("--out", default="out", help="directory for report.md, JSON and PNGs")
    rep.add_argument("--quick", action="store_true", help="every experiment's --quick")
    rep.add_argument("--seed", type=int, default=0)
    rep.add_argument("--data", default=None,
                     help="the door benchmark's data directory (default: the shared greg_door)")
    rep.add_argument("--log", default=None, help="a CARMEN log for the carmen experiment "
                     "(default: the first *.clf / *.log under /work/shared/data)")
    rep.set_defaults(func=cmd_report)

    imp_top = sub.add_parser("import", help="convert datasets for replay and the cores")
    imps = imp_top.add_subparsers(dest="import_what", required=True)
    ir = imps.add_parser("rosbag", help="a ROS 1 / rosbag2 (sqlite3, MCAP) bag into a "
                         "session (.rrd) that replays")
    ir.add_argument("bag")
    ir.add_argument("-o", "--out", required=True, help="the .rrd to write")
    ir.add_argument("--map", default=None, help="topic → key, e.g. /scan=scan,/odom=odom "
                    "(common names are mapped by default)")
    ir.add_argument("--ns", default="robot", help="namespace of the keys")
    ir.add_argument("--odom-frame", default="odom", help="TF odometry: the parent frame")
    ir.add_argument("--base-frame", default="base_link", help="TF odometry: the child frame")
    ir.add_argument("--robot", default=None, help="robot description (laser mount for the views)")
    ir.add_argument("--force", action="store_true", help="replace OUT if it exists")
    ir.set_defaults(func=cmd_import_rosbag)
    ic = imps.add_parser("carmen", help="a CARMEN log into a ROS 2 bag, or a session (.rrd), "
                         "on the stack's keys")
    ic.add_argument("log")
    ic.add_argument("-o", "--out", required=True, help="the bag directory, or an .rrd, to write")
    ic.add_argument("--ns", default="robot", help="namespace of the bag topics")
    ic.add_argument("--odometry", choices=["auto", "log", "synthetic"], default="auto")
    ic.add_argument("--seed", type=int, default=0, help="seed of synthetic odometry")
    ic.add_argument("--max-range", type=float, default=50.0,
                    help="range_max of FLASER scans (readings at or beyond it: no return)")
    ic.add_argument("--time-offset", type=float, default=0.0, help="seconds added to stamps")
    ic.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3")
    ic.add_argument("--force", action="store_true", help="replace OUT if it exists")
    ic.set_defaults(func=cmd_import_carmen)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"fremen-nav: config error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError, StorageError, RuntimeError) as exc:
        logging.getLogger("fremen_nav").debug("failed", exc_info=True)
        print(f"fremen-nav: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
