"""Credentials out of what perch prints or records about a camera source.

Camera specs carry passwords (``rtsp://admin:secret@10.0.0.2/stream``,
``http://pilot:hunter2@cam.local/video.mjpg``, ``...?user=admin&password=secret``,
a GStreamer ``rtspsrc ... user-pw=secret``). :func:`redact_credentials` is the
one function that removes them; every source's name and every
:class:`~perch.sources.base.SourceError` message goes through it, and so does
everything ``perch fly`` prints or writes to the flight log about its camera.
"""

from __future__ import annotations

import re

__all__ = ["REDACTED", "redact_credentials"]

#: What a secret is replaced with.
REDACTED = "***"

# scheme://userinfo@ : the userinfo is everything up to the last '@' of the authority
# (users type a raw '@' in passwords), i.e. before the first '/', '?', '#' or blank.
_USERINFO = re.compile(r"(?P<scheme>\b[a-z][a-z0-9+.-]*://)(?P<userinfo>[^/?#\s]*)@",
                       re.IGNORECASE)
# key=value secrets: URL queries (?password=...), GStreamer properties (user-pw=...).
_SECRET_KEYS = ("password", "passwd", "pass", "pwd", "user-pw", "proxy-pw", "secret",
                "token", "access_token", "api_key", "apikey", "auth")
_KEY_VALUE = re.compile(
    r"(?P<key>(?<![\w-])(?:" + "|".join(re.escape(k) for k in _SECRET_KEYS) + r")\s*=\s*)"
    r"(?P<value>\"[^\"]*\"|'[^']*'|[^&\s!;,]+)",
    re.IGNORECASE)


def _userinfo(match: re.Match[str]) -> str:
    user, colon, _password = match["userinfo"].partition(":")
    # user:password -> user:***; a lone user part may itself be a token: all of it.
    kept = f"{user}:{REDACTED}" if colon else REDACTED
    return f"{match['scheme']}{kept}@"


def redact_credentials(text: str) -> str:
    """``text`` with every URL password (``scheme://user:***@``, a lone ``token@`` as
    ``***@``) and every ``password=``/``token=``/``user-pw=``... value replaced by
    :data:`REDACTED`. Text without credentials comes back unchanged."""
    text = _USERINFO.sub(_userinfo, text)
    return _KEY_VALUE.sub(lambda m: f"{m['key']}{REDACTED}", text)
