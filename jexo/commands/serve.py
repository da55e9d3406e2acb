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
    parser.add_argument("--seed", type=int, default=0,
                        help="PRNG seed of the Monte-Carlo propagation (default 0)")


def run(args) -> int:
    import logging

    from jexo.errors import ConfigError
    from jexo.serve.server import JexoServer, load_realtime

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    controller = load_realtime(args.model, seed=args.seed)
    try:
        server = JexoServer(controller, host=args.host, port=args.port, ui_port=args.ui_port)
    except OSError as err:
        raise ConfigError(f"cannot bind {args.host} (UDP {args.port}, page {args.ui_port}): "
                          f"{err.strerror}") from None
    print(server.announce(), flush=True)
    return server.run()
