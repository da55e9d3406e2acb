"""The page's access token: generated at start (as Jupyter does) or given by the operator.

The token is required by the page, its websocket and every ``/api`` endpoint; it is
compared in constant time (:func:`hmac.compare_digest`) and never written to a log (only
the start-up line printed on the terminal carries it, in the page's URL). A browser that
opened ``/?token=...`` (or typed the token into the login form) gets it as an HttpOnly,
SameSite=Strict cookie, so the token leaves the address bar and no other site can send it.
"""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path

from jexo.errors import ConfigError

TOKEN_ENV = "JEXO_SERVE_TOKEN"
MIN_TOKEN_LENGTH = 16


def generate_token() -> str:
    """A fresh random token (256 bits, URL-safe)."""
    return secrets.token_urlsafe(32)


def resolve_token(token: str | None = None, token_file: str | os.PathLike | None = None,
                  environ=os.environ) -> tuple[str, str]:
    """The token to require and where it came from: ``--token``, ``--token-file``, the
    :data:`TOKEN_ENV` variable, else a generated one. ConfigError for a short token."""
    if token is not None and token_file is not None:
        raise ConfigError("give the token once: --token or --token-file, not both")
    if token_file is not None:
        path = Path(token_file)
        try:
            token, source = path.read_text().strip(), f"file {path}"
        except OSError as err:
            raise ConfigError(f"cannot read the token file {path}: {err.strerror}") from None
    elif token is not None:
        source = "--token"
    elif environ.get(TOKEN_ENV):
        token, source = environ[TOKEN_ENV].strip(), f"${TOKEN_ENV}"
    else:
        return generate_token(), "generated"
    if len(token) < MIN_TOKEN_LENGTH or not token.isprintable() or " " in token:
        raise ConfigError(f"the page token from {source} must be at least {MIN_TOKEN_LENGTH} "
                          f"printable characters without spaces (got {len(token)})")
    return token, source


def token_matches(given: str | None, expected: str) -> bool:
    """Constant-time comparison; False for a missing token."""
    if not given:
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), expected.encode())
