"""``rhlf camera``: the ceiling camera workstation (calibration, marker sheets, images to pose fixes).

Needs the ``vision`` extra (OpenCV 5): ``pip install -e '.[vision]'``. See docs/camera.md and hardware.md.
"""
from __future__ import annotations

import argparse
import logging
import re
import sys
from pathlib import Path

from rhlf.runtime.signals import exit_status, stop_signals
from rhlf.vision.calibration import (Calibration, CalibrationError, MarkerSet, RobotMarker, load_calibration,
                                     load_survey, save_calibration)

from .exits import RuntimeFailure, UsageError

VISION_HINT = "rhlf camera needs OpenCV 5: pip install -e '.[vision]'"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


def register(subparsers) -> None:
    """Add the ``camera`` subcommand and its own subcommands."""
    p = subparsers.add_parser(
        "camera", help="the ceiling camera workstation: calibration, marker sheets, images to pose fixes",
        description="Calibrate a ceiling camera, print the robots' markers and turn camera images into pose "
                    "fixes on the team bus and as UDP rhlf.camera_fix datagrams (docs/camera.md).")
    sub = p.add_subparsers(dest="camera_command", metavar="STEP")
    sub.required = True

    q = sub.add_parser("calibrate-intrinsics", help="camera matrix and distortion from board images",
                       description="Find a checkerboard or ChArUco board in each image (at least 3 views at "
                                   "different angles, covering the image) and write the camera matrix, the "
                                   "distortion and the reprojection error to a calibration TOML.")
    q.add_argument("images", nargs="+", help="image files or folders of images")
    q.add_argument("--board", choices=("checkerboard", "charuco"), default="checkerboard")
    q.add_argument("--squares", required=True, metavar="COLSxROWS", help="the board's size in squares, e.g. 9x6")
    q.add_argument("--square-mm", type=float, required=True, help="side of one square, mm")
    q.add_argument("--marker-mm", type=float, help="ChArUco: side of its markers, mm")
    q.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco: its markers' dictionary")
    q.add_argument("--out", required=True, help="calibration TOML to write")
    q.set_defaults(func=calibrate_intrinsics)

    f = sub.add_parser("calibrate-floor", help="the camera's pose over the floor from surveyed floor markers",
                       description="From one image of at least 4 markers lying on the floor at surveyed positions "
                                   "(not all on one line), find the camera's pose over the floor, report the "
                                   "residual on the floor in mm, and write the complete calibration TOML.")
    f.add_argument("image", help="the image of the floor markers")
    f.add_argument("--intrinsics", required=True, help="calibration TOML from calibrate-intrinsics")
    f.add_argument("--survey", required=True,
                   help="TOML: dictionary = \"DICT_4X4_50\" and one [[marker]] (id, x, y in m) per floor marker")
    f.add_argument("--markers", help="TOML whose [markers] table (the robots' markers) goes into the output "
                                     "(default: the intrinsics file's)")
    f.add_argument("--out", required=True, help="calibration TOML to write")
    f.set_defaults(func=calibrate_floor)

    m = sub.add_parser("markers", help="printable marker sheets (PNG or PDF)",
                       description="Draw each robot's marker at its true size with its id and robot name beside "
                                   "it, from a calibration's [markers] table or from --robot NAME=ID.")
    m.add_argument("calibration", nargs="?", help="calibration TOML with a [markers] table")
    m.add_argument("--robot", action="append", default=[], metavar="NAME=ID", help="a robot and its marker id")
    m.add_argument("--dictionary", help="ArUco dictionary (default: the calibration's, else DICT_4X4_50)")
    m.add_argument("--size-mm", type=float, help="the marker's black square, mm (default: the calibration's side_m)")
    m.add_argument("--dpi", type=float, default=300.0, help="print resolution (default 300)")
    m.add_argument("--out", required=True, help="sheet.png (one file per page) or sheet.pdf")
    m.set_defaults(func=markers)

    c = sub.add_parser("record", help="save a camera's frames to an image folder with their time stamps",
                       description="Read frames from a V4L2 device or a video file and write them as PNG files with "
                                   "their capture times (times.csv: the driver's time stamps for a device, "
                                   "s of the monotonic clock): calibration views, latency measurements, "
                                   "test recordings for rhlf camera run.")
    c.add_argument("source", help="/dev/videoN or a video file")
    c.add_argument("--out", required=True, help="folder to write (created)")
    c.add_argument("--frames", type=int, default=100, help="how many frames to save (default 100)")
    c.add_argument("--every", type=int, default=1, help="save one frame in N (default 1: every frame)")
    c.add_argument("--size", metavar="WxH", help="ask a device for this image size, e.g. 1280x720")
    c.set_defaults(func=record)

    r = sub.add_parser("run", help="frames to pose fixes on the team bus and/or UDP",
                       description="Read every configured camera's frames (V4L2 device, video file or image "
                                   "folder), detect the robots' markers and publish each robot's pose with its "
                                   "covariance and image time (see rhlf/runtime/camera_station.py and "
                                   "docs/camera.md for the configuration).")
    r.add_argument("config", help="the workstation configuration (TOML)")
    r.add_argument("--print", action="store_true", help="also print each fix as a JSON line on standard output")
    r.add_argument("--record", metavar="FILE", help="write the workstation's MCAP recording (its fixes, its log; "
                                                    "default: station.record, else none)")
    r.add_argument("--record-frames", type=float, default=None, metavar="HZ",
                   help="also keep each camera's frames in the recording, HZ per camera (JPEG, "
                        "foxglove.CompressedImage on /camera/ID/image; default: station.record_frames_hz, else none)")
    r.add_argument("-v", "--verbose", action="store_true", help="log what happens")
    r.set_defaults(func=run)


def _vision():
    """Fail with the install hint when OpenCV is missing."""
    try:
        import cv2  # noqa: F401
    except ImportError:
        raise RuntimeFailure(VISION_HINT) from None


def _images(paths: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        out += sorted(x for x in p.iterdir() if x.suffix.lower() in IMAGE_SUFFIXES) if p.is_dir() else [p]
    return out


def _read(path: Path):
    import cv2
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise CalibrationError(f"{path}: not an image OpenCV can read")
    return image


def calibrate_intrinsics(args: argparse.Namespace) -> int:
    """Handler of ``rhlf camera calibrate-intrinsics``."""
    _vision()
    from rhlf.vision.calibrate import BoardSpec, calibrate_intrinsics as calibrate
    size = re.fullmatch(r"(\d+)[xX](\d+)", args.squares)
    if size is None:
        raise UsageError(f"--squares must be COLSxROWS such as 9x6, got {args.squares!r}")
    board = BoardSpec(args.board, (int(size[1]), int(size[2])), args.square_mm / 1000.0,
                      args.marker_mm / 1000.0 if args.marker_mm else None, args.dictionary)
    res = calibrate([_read(p) for p in _images(args.images)], board)
    save_calibration(res.calibration(), args.out, header=f"rhlf camera calibrate-intrinsics: {res.views_used} of "
                                                          f"{res.views_total} views of a {args.board}")
    w, h = res.image_size
    print(f"{w}x{h}: fx {res.K[0, 0]:.1f} fy {res.K[1, 1]:.1f} cx {res.K[0, 2]:.1f} cy {res.K[1, 2]:.1f} px, "
          f"dist {', '.join(f'{v:.4f}' for v in res.dist)}; reprojection error {res.rms_px:.3f} px "
          f"({res.views_used} of {res.views_total} images used); written to {args.out}")
    return 0


def calibrate_floor(args: argparse.Namespace) -> int:
    """Handler of ``rhlf camera calibrate-floor``."""
    _vision()
    from rhlf.vision.calibrate import calibrate_floor as calibrate
    intr = load_calibration(args.intrinsics)
    survey = load_survey(args.survey)
    markers = load_calibration(args.markers).require_markers() if args.markers else intr.markers
    res = calibrate(_read(Path(args.image)), intr, survey.positions, survey.dictionary)
    notes = dict(intr.notes)
    notes["floor_residual_mm"] = round(res.rms_mm, 2)
    cal = Calibration(intr.image_size, intr.K, intr.dist, res.R, res.t, markers, notes)
    save_calibration(cal, args.out, header=f"rhlf camera calibrate-floor: {len(res.residual_mm)} floor markers, "
                                           f"residual {res.rms_mm:.1f} mm RMS, {res.max_mm:.1f} mm max")
    c = cal.model().centre_m
    for mid, mm in sorted(res.residual_mm.items()):
        print(f"  marker {mid:4d} at ({survey.positions[mid][0]:.3f}, {survey.positions[mid][1]:.3f}) m: {mm:.1f} mm")
    print(f"camera at ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m; floor residual {res.rms_mm:.1f} mm RMS, "
          f"{res.max_mm:.1f} mm max over {len(res.residual_mm)} markers"
          + (f"; not found: {list(res.missing)}" if res.missing else "") + f"; written to {args.out}")
    if markers is None:
        print("note: no [markers] table yet: add the robots' markers (docs/camera.md) before rhlf camera run",
              file=sys.stderr)
    return 0


def _marker_set(args: argparse.Namespace) -> MarkerSet:
    cal = load_calibration(args.calibration).require_markers() if args.calibration else None
    robots = dict(cal.robots) if cal else {}
    for spec in args.robot:
        name, _, mid = spec.partition("=")
        if not name or not mid.isdigit():
            raise CalibrationError(f"--robot must be NAME=ID, e.g. R1=1, got {spec!r}")
        robots[name] = RobotMarker(name, int(mid), 0.0)
    if not robots:
        raise CalibrationError("no markers: give a calibration with a [markers] table or --robot NAME=ID")
    side = args.size_mm / 1000.0 if args.size_mm else (cal.side_m if cal else None)
    if side is None:
        raise CalibrationError("--size-mm is needed without a calibration")
    return MarkerSet(args.dictionary or (cal.dictionary if cal else "DICT_4X4_50"), side, robots)


def markers(args: argparse.Namespace) -> int:
    """Handler of ``rhlf camera markers``."""
    _vision()
    from rhlf.vision.sheets import marker_pages, save_pages
    ms = _marker_set(args)
    pages = marker_pages([(r.id, r.robot) for r in ms.robots.values()], ms.dictionary, ms.side_m * 1000.0, args.dpi)
    written = save_pages(pages, args.out, args.dpi)
    print(f"{len(ms.robots)} markers ({ms.dictionary}, {ms.side_m * 1000:g} mm) on {len(pages)} page(s): "
          f"{', '.join(map(str, written))}; print at 100 % and measure the black square")
    return 0


def record(args: argparse.Namespace) -> int:
    """Handler of ``rhlf camera record``."""
    _vision()
    from rhlf.vision.sources import open_source, write_image_folder
    if args.frames < 1 or args.every < 1:
        raise UsageError("--frames and --every must be at least 1")
    size = None
    if args.size is not None:
        m = re.fullmatch(r"(\d+)[xX](\d+)", args.size)
        if m is None:
            raise UsageError(f"--size must be WxH such as 1280x720, got {args.size!r}")
        size = (int(m[1]), int(m[2]))
    if Path(args.source).is_dir():
        raise UsageError(f"{args.source} is a folder already; record reads a device or a video file")

    def frames(src):
        for frame in src:
            if frame.seq // args.every >= args.frames:
                return
            if frame.seq % args.every == 0:
                yield frame

    with open_source(args.source, image_size=size) as src:
        write_image_folder(args.out, frames(src))
    saved = len(list(Path(args.out).glob("frame_*.png")))
    print(f"{saved} frames from {args.source} in {args.out} (times in {args.out}/times.csv)")
    return 0


def _recording_options(args: argparse.Namespace, cfg) -> tuple[str | None, float]:
    """The recording file and the frames per second per camera it keeps (the command line's, else the
    configuration's); checks them and that the ``record`` extra is there when a recording is asked for."""
    record = args.record or cfg.record
    frames_hz = cfg.record_frames_hz if args.record_frames is None else args.record_frames
    if not frames_hz >= 0:
        raise UsageError(f"--record-frames {frames_hz:g}: must be a rate >= 0 Hz")
    if frames_hz and not record:
        raise UsageError("--record-frames needs a recording to keep the frames in: --record FILE (or station.record)")
    if record:
        from .rhlf_recording import require_record_extra
        require_record_extra()
    return record, frames_hz


def _open_station_recording(path: str, cfg, now):
    """The workstation's recording, with its ``run`` metadata (code version, configuration file and hash,
    cameras and their sources)."""
    from rhlf.recording.meta import run_metadata
    from rhlf.runtime.recorder import open_recording
    meta = run_metadata("camera station", "", "", "", 0.0, "camera workstation", cfg.source or None,
                        extra={"cameras": {n: c.source for n, c in cfg.cameras.items()}, "lab": cfg.lab or ""})
    return open_recording(path, meta, now, ros2=False)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf camera run``."""
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    _vision()
    from rhlf.runtime.camera_station import FixPublisher, load_station_config, run_station
    from rhlf.runtime.config import load_lab_config
    from rhlf.runtime.lab import WallClock, bus_factory
    cfg = load_station_config(args.config)
    if cfg.lab is None and not cfg.udp and not args.print and not (args.record or cfg.record):
        raise UsageError(f"{args.config}: nothing to publish to: set station.lab and/or station.udp (or use --print "
                         "or --record)")
    record, frames_hz = _recording_options(args, cfg)
    factory = bus_factory(load_lab_config(cfg.lab)) if cfg.lab is not None else None
    clock = WallClock()                 # team time as rhlf run keeps it
    recording = _open_station_recording(record, cfg, clock.now) if record else None
    publisher = FixPublisher(factory, cfg.udp, sys.stdout if args.print else None, clock.now, recording=recording)
    targets = (["the team bus of " + cfg.lab] if cfg.lab else []) + [f"udp {h}:{p}" for h, p in cfg.udp] \
        + (["standard output"] if args.print else []) + ([f"the recording {record}"] if record else [])
    print(f"rhlf camera run: cameras {', '.join(f'{n} ({c.source})' for n, c in cfg.cameras.items())}; "
          f"publishing to {', '.join(targets)}", file=sys.stderr)
    from rhlf.runtime.recorder import closing_recording
    try:
        with closing_recording(recording), stop_signals() as watch:   # SIGTERM (a service's stop) ends it as Ctrl-C
            stats, errors = run_station(cfg, publisher, team_clock=clock.now,
                                        frames=recording.frame_tap(frames_hz) if frames_hz else None)
    finally:
        publisher.close()
    for name, st in stats.items():
        unknown = ", ".join(f"{i} ({n}x)" for i, n in sorted(st.unknown_ids.items()))
        print(f"camera {name}: {st.frames} frames, {st.fixes} fixes"
              + (f", unknown ids {unknown}" if unknown else "")
              + (f", {sum(st.duplicate_ids.values())} duplicated-id detections refused" if st.duplicate_ids else "")
              + (f", {st.misshapen} misshapen markers refused" if st.misshapen else "")
              + (f"; stopped: {errors[name]}" if name in errors else ""), file=sys.stderr)
    if watch.signum is not None:
        return exit_status(watch.signum)
    if errors:
        raise RuntimeFailure(f"{len(errors)} of {len(stats)} cameras stopped on an error")
    return 0
