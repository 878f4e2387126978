"""The optional bearer token: which paths it guards and the check itself (applied by the middleware)."""

from __future__ import annotations

import hmac

#: Probes: always answered without a token (a health check has none).
PROBE_PATHS = frozenset({"/healthz", "/readyz"})
#: The API description: public unless the server is started with ``public_docs: false``.
DOCS_PATHS = frozenset({"/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"})
#: Paths answered without a token by default: probes and the API description.
PUBLIC_PATHS = PROBE_PATHS | DOCS_PATHS


def public_paths(public_docs: bool) -> frozenset[str]:
    """Paths a server answers without its token."""
    return PUBLIC_PATHS if public_docs else PROBE_PATHS


def bearer_problem(authorization: str | None, token: str) -> str | None:
    """Why ``authorization`` (the header's value) does not carry ``token``, or None if it does.

    The comparison takes constant time, so the token cannot be guessed from response timings.
    """
    scheme, _, given = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not given.strip():
        return "missing bearer token: send 'Authorization: Bearer <token>'"
    if not hmac.compare_digest(given.strip().encode("utf-8"), token.encode("utf-8")):
        return "wrong bearer token"
    return None
