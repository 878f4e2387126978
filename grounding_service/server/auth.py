"""The optional bearer token: which paths it guards and the check itself (applied by the middleware)."""

from __future__ import annotations

import hmac

#: Paths answered without a token: probes and the API description.
PUBLIC_PATHS = frozenset({"/healthz", "/readyz", "/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"})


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
