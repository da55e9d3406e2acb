"""``jexo serve --model RUN_DIR``: UDP references for an exoskeleton loop + the therapist page."""

from __future__ import annotations

HELP = "serve a trained controller over UDP (docs/protocol.md) with the therapist's web page"

DEFAULT_UDP_PORT = 9333
DEFAULT_UI_PORT = 8333


def add_arguments(parser) -> None:
    parser.add_argument("--model", required=True, metavar="RUN_DIR",
                        help="a training run directory (or its controller/ artefact)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind, UDP and page (default 127.0.0.1: this machine "
                        "only; 0.0.0.0 listens on every interface, with no authentication)")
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


def run(args) -> int:
    import logging

    from jexo.errors import ConfigError
    from jexo.serve.server import JexoServer, load_realtime

    handler = logging.StreamHandler()  # jexo's own log (therapist changes) at INFO
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
    logging.getLogger("jexo").addHandler(handler)
    logging.getLogger("jexo").setLevel(logging.INFO)
    logging.getLogger("jexo").propagate = False  # libraries may configure the root logger
    if args.step_every < 1:
        raise ConfigError(f"--step-every must be >= 1, got {args.step_every}")
    options = {"mode": args.mode} | ({} if args.n_samples is None
                                     else {"n_samples": args.n_samples})
    deadline_s = None if args.deadline_ms is None else args.deadline_ms / 1e3
    # Loads the artefact and compiles the step now, not on the exoskeleton's first samples.
    controller = load_realtime(args.model, seed=args.seed, step_every=args.step_every,
                               deadline_s=deadline_s, **options)
    try:
        server = JexoServer(controller, host=args.host, port=args.port, ui_port=args.ui_port)
    except OSError as err:
        raise ConfigError(f"cannot bind {args.host} (UDP {args.port}, page {args.ui_port}): "
                          f"{err.strerror}") from None
    print(server.announce(), flush=True)
    return server.run()
