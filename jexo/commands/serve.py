"""``jexo serve --model RUN_DIR``: UDP references for an exoskeleton loop + the therapist page."""

from __future__ import annotations

HELP = "serve a trained controller over UDP (docs/protocol.md) with the therapist's web page"

DEFAULT_UDP_PORT = 9333
DEFAULT_UI_PORT = 8333
DEFAULT_SESSIONS_DIR = "sessions"


def add_arguments(parser) -> None:
    parser.add_argument("--model", required=True, metavar="RUN_DIR",
                        help="a training run directory (or its controller/ artefact)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind, UDP and page (default 127.0.0.1: this machine "
                        "only; another address needs --peer or --keyed)")
    parser.add_argument("--port", type=int, default=DEFAULT_UDP_PORT,
                        help=f"UDP port for sensor samples (default {DEFAULT_UDP_PORT})")
    parser.add_argument("--ui-port", type=int, default=DEFAULT_UI_PORT,
                        help=f"HTTP port of the therapist page (default {DEFAULT_UI_PORT})")
    parser.add_argument("--step-every", type=int, default=1, metavar="K",
                        help="run the controller step every K-th sensor sample (default 1: "
                        "every sample; 7 is the paper's ~50 Hz at 333 Hz)")
    parser.add_argument("--deadline-ms", type=float, default=None,
                        help="a step slower than this is 'late' and answered transparent "
                        "(default: K sensor periods, 3 ms per period)")
    parser.add_argument("--mode", choices=("mc", "sigma"), default="mc",
                        help="propagation: Monte-Carlo (the paper's, default) or sigma points")
    parser.add_argument("--n-samples", type=int, default=None,
                        help="Monte-Carlo samples per step (default: the controller's, 256)")
    parser.add_argument("--seed", type=int, default=0,
                        help="PRNG seed of the Monte-Carlo propagation (default 0)")
    parser.add_argument("--realtime-priority", type=int, default=None, metavar="1-99",
                        help="run the UDP loop's thread at this SCHED_FIFO priority (Linux; "
                        "needs root or an rtprio limit; default: normal priority)")
    access = parser.add_argument_group("access")
    access.add_argument("--token", default=None,
                        help="the page's token (default: $JEXO_SERVE_TOKEN, else generated "
                        "and printed with the page URL); prefer --token-file: a command "
                        "line is visible to other users")
    access.add_argument("--token-file", default=None, metavar="FILE",
                        help="read the page's token from FILE")
    access.add_argument("--peer", default=None, metavar="HOST[:PORT]",
                        help="accept sensor datagrams only from this address (default: "
                        "loopback senders only, any sender with --keyed; required when "
                        "--host is not loopback and the protocol is unkeyed)")
    access.add_argument("--keyed", action="store_true",
                        help="the keyed protocol (version 2, docs/protocol.md) for a shared "
                        "network: every datagram carries an HMAC-SHA256 tag; the key from "
                        "$JEXO_SERVE_KEY, else generated and printed at start")
    access.add_argument("--key-file", default=None, metavar="FILE",
                        help="the keyed protocol with the key in FILE (64 hex digits; implies "
                        "--keyed)")
    safety = parser.add_argument_group("safe changes")
    safety.add_argument("--ramp-cm-s", type=float, default=2.0,
                        help="ramp rate of overrides: cm/s for step height, length and "
                        "clearance, cm/s per second for step velocity (default 2)")
    safety.add_argument("--ramp-phase-pct-s", type=float, default=2.0,
                        help="ramp rate of the phase advance, %% of the cycle per second "
                        "(default 2)")
    safety.add_argument("--on-disconnect", choices=("hold", "release"), default="hold",
                        help="when the last page disconnects: hold the commands (default) or "
                        "ramp everything back to self-selected")
    record = parser.add_argument_group("recording")
    record.add_argument("--sessions", default=DEFAULT_SESSIONS_DIR, metavar="DIR",
                        help="record each session into a new directory under DIR (default "
                        f"./{DEFAULT_SESSIONS_DIR}); list and replay with jexo replay")
    record.add_argument("--no-record", action="store_true", help="do not record the session")
    record.add_argument("--label", default=None, help="appended to the session's directory")
    record.add_argument("--subject", default="unknown",
                        help="subject id written into the recorded logs' sidecars")
    record.add_argument("--trial-condition", default="mixed",
                        help="trial condition of the recorded logs (default mixed)")
    record.add_argument("--operator", default=None, help="written into the sidecars")
    record.add_argument("--site", default=None, help="written into the sidecars")


def run(args) -> int:
    import gc
    import logging
    import sys
    from pathlib import Path

    from jexo.errors import ConfigError
    from jexo.serve.auth import resolve_token
    from jexo.serve.keyed import resolve_key
    from jexo.serve.ramp import RAMP_RATES, CommandRamp
    from jexo.serve.record import SessionRecorder, check_sidecar
    from jexo.serve.server import JexoServer, load_realtime
    from jexo.serve.session import Session
    from jexo.serve.udp import is_loopback

    if args.step_every < 1:
        raise ConfigError(f"--step-every must be >= 1, got {args.step_every}")
    for name in ("ramp_cm_s", "ramp_phase_pct_s"):
        if not getattr(args, name) > 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be positive")
    # Refusals first: seconds before the model loads and compiles, nothing written.
    key, key_source = resolve_key(args.keyed, args.key_file)
    if args.peer is None and key is None and not is_loopback(args.host):
        raise ConfigError(f"binding beyond loopback ({args.host}) needs a peer: the address of "
                          f"the exoskeleton's computer (--peer HOST[:PORT]), or the keyed "
                          f"protocol (--keyed)")
    sidecar = {"subject_id": args.subject, "trial_condition": args.trial_condition,
               "operator": args.operator, "site": args.site}
    if not args.no_record:
        check_sidecar(sidecar)
    token, token_source = resolve_token(args.token, args.token_file)
    ramp = CommandRamp({kind: args.ramp_cm_s / 100.0 for kind in RAMP_RATES},
                       args.ramp_phase_pct_s)
    options = {"mode": args.mode} | ({} if args.n_samples is None
                                     else {"n_samples": args.n_samples})
    deadline_s = None if args.deadline_ms is None else args.deadline_ms / 1e3
    # Loads the artefact and compiles the step now, not on the exoskeleton's first samples.
    controller = load_realtime(args.model, seed=args.seed, step_every=args.step_every,
                               deadline_s=deadline_s, **options)
    try:
        server = JexoServer(controller, host=args.host, port=args.port, ui_port=args.ui_port,
                            session=Session(on_disconnect=args.on_disconnect), token=token,
                            peer=args.peer, ramp=ramp,
                            realtime_priority=args.realtime_priority, key=key,
                            collect_after_reply=True)
    except OSError as err:
        raise ConfigError(f"cannot bind {args.host} (UDP {args.port}, page {args.ui_port}): "
                          f"{err.strerror}") from None
    if not args.no_record:  # only once the server is bound: no empty session on a refusal
        info = {"model": str(Path(args.model).resolve()),
                "model_created": controller.controller.meta.created,
                "step_every": args.step_every,
                "deadline_s": controller.deadline_s, "seed": args.seed, "mode": args.mode,
                "n_samples": controller.controller.config.n_samples,
                "ramp": {"rates_si_per_s": ramp.rate_by_kind,
                         "phase_advance_pct_per_s": ramp.phase_rate},
                "on_disconnect": args.on_disconnect, "peer": args.peer,
                "protocol_version": server.udp.version,
                "host": args.host, "port": server.udp_address[1]}
        try:
            server.attach_recorder(SessionRecorder(args.sessions, info, sidecar,
                                                   label=args.label))
        except BaseException:
            server.stop()
            raise
    # jexo's own log (therapist changes, page events) at INFO, set up only once serving.
    # Formatted and written by a thread of its own: a log call only queues its record.
    import logging.handlers
    import queue

    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
    records: queue.SimpleQueue = queue.SimpleQueue()
    writer = logging.handlers.QueueListener(records, handler)
    writer.start()
    logging.getLogger("jexo").addHandler(logging.handlers.QueueHandler(records))
    logging.getLogger("jexo").setLevel(logging.INFO)
    logging.getLogger("jexo").propagate = False  # libraries may configure the root logger
    # A thread that wants the GIL (the UDP loop, after its step) waits at most this long
    # for another (the recorder formatting a flush, the page's stream): 0.5 ms, not 5 ms.
    sys.setswitchinterval(5e-4)
    gc.collect()
    gc.freeze()  # the model and jax's objects: out of every later full collection's scan
    print(server.announce(), flush=True)  # the terminal only: the URL carries the token
    print(f"page token: {token_source}", flush=True)
    if key is not None:  # the terminal only, as the token; never logged or recorded
        print(f"UDP key (keyed protocol): {key.hex() if key_source == 'generated' else ''}"
              f"{'' if key_source == 'generated' else 'from ' + key_source}", flush=True)
    try:
        return server.run()
    finally:
        writer.stop()  # writes what is queued
