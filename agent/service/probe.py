"""``python -m agent.service.probe PATH``: the container's health check.

GETs ``PATH`` from the service on this machine's loopback (``localhost``, the port and
scheme of the settings: HTTPS when ``STEPAGENT_TLS_CERT`` is set) and exits 0 on a 200,
1 otherwise, saying why on stderr. The certificate is not verified: the probe talks to
its own container's loopback, where a site's certificate (issued for the site's name)
would not match ``localhost`` anyway.
"""

from __future__ import annotations

import ssl
import sys
import urllib.error
import urllib.request
from collections.abc import Sequence

from agent.errors import StepAgentError
from agent.settings import load_settings

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Probe the service once; the exit status says whether it answered 200."""
    args = list(sys.argv[1:] if argv is None else argv)
    path = args[0] if args else "/api/v1/health"
    try:
        settings = load_settings()
    except StepAgentError as exc:
        print(f"probe: {exc}", file=sys.stderr)
        return 1
    scheme = "https" if settings.tls_cert is not None else "http"
    url = f"{scheme}://localhost:{settings.service_port}{path}"
    context = ssl.create_default_context()
    context.check_hostname = False  # loopback of its own container (see above)
    context.verify_mode = ssl.CERT_NONE
    try:
        with urllib.request.urlopen(url, timeout=4, context=context) as answer:
            ok = answer.status == 200
    except (urllib.error.URLError, OSError) as exc:
        print(f"probe: {url}: {exc}", file=sys.stderr)
        return 1
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
