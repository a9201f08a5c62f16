"""``dima-serve`` / ``python -m service``: serve the planners over HTTP with uvicorn.

Flags mirror the settings (``--port 8000 --models '["tiny","base"]'``), the environment
(``DIMA_PORT``...) is read too; flags win. One worker per process: the metrics live in the
process, so scale out with one container per replica behind a load balancer.
"""

from __future__ import annotations

import sys

from service.app import create_app
from service.server import serve
from service.settings import Settings


def main(argv: list[str] | None = None) -> int:
    settings = Settings(_cli_parse_args=sys.argv[1:] if argv is None else argv, _cli_prog_name="dima-serve")
    app = create_app(settings)
    serve(app, app.state.dima, settings.host, settings.port, settings.drain_grace_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
