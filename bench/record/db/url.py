"""The results database's address: ``sqlite:///PATH`` (the default, the runs folder's own
``index.sqlite``) or ``postgresql://USER@HOST[:PORT]/DB`` (a shop's server; the password from
``$PGPASSWORD`` or ``~/.pgpass``, as libpq reads them, or ``USER:PASS@``), from
``--db``, else ``$VALVEBENCH_DB``, else the default.

A password never leaves this module in clear: :func:`mask` replaces it with ``***`` in
every address the program prints or logs, and :func:`scrub` takes it out of any text (a
driver's error message) before it is shown.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote, unquote, urlsplit

from ..format import INDEX

#: the environment variable read when ``--db`` is not given
ENV = "VALVEBENCH_DB"
SCHEMES = {"sqlite": "sqlite", "postgresql": "postgresql", "postgres": "postgresql"}


class UrlError(ValueError):
    """An address that is not a results database's (the message holds it masked)."""


@dataclass(frozen=True)
class DbUrl:
    """A parsed address. ``kind``: ``sqlite`` or ``postgresql``; ``path`` the SQLite
    file; ``text`` the address as given (secret: print :attr:`masked`)."""

    kind: str
    text: str
    path: Path | None = None
    password: str = ""

    @property
    def masked(self) -> str:
        """The address with its password as ``***``: what may be shown."""
        return mask(self.text)

    @property
    def is_postgres(self) -> bool:
        return self.kind == "postgresql"

    def same_file(self, other: Path) -> bool:
        """Whether this is the SQLite file ``other``."""
        if self.path is None:
            return False
        try:
            return self.path.resolve() == other.resolve()
        except OSError:
            return False

    def __repr__(self) -> str:  # never the password, also in a traceback or a debugger
        return f"DbUrl({self.masked!r})"

    __str__ = __repr__


#: ``scheme://user:`` then the password, up to the LAST ``@`` (a password may hold ``@``,
#: ``/``, ``#``, ``?``: whatever stands between the user's colon and the host is secret)
_CREDENTIALS = re.compile(r"(?s)^([A-Za-z][A-Za-z0-9+.-]*://)([^:@/?#\[\]]*):(.*)@")
_QUERY_PASSWORD = re.compile(r"(?i)(password=)[^&#]*")


def mask(text: str) -> str:
    """``text`` (an address) with everything between the user's ``:`` and the last ``@``
    (the password, whatever characters it holds) and any ``password=`` option replaced by
    ``***``."""
    m = _CREDENTIALS.match(text)
    if m is not None:
        text = f"{m.group(1)}{m.group(2)}:***@{text[m.end() :]}"
    return _QUERY_PASSWORD.sub(r"\1***", text)


def _split(text: str) -> tuple[str, str | None, str]:
    """``scheme://user:password@rest`` as (user, password, rest), the password as far as
    the last ``@``; (user, None, rest) for ``scheme://user@rest``; ("", None, rest)
    without user info. User and password percent-decoded."""
    rest = text.partition("://")[2]
    m = _CREDENTIALS.match(text)
    if m is not None:
        return unquote(m.group(2)), unquote(m.group(3)), text[m.end() :]
    user, at, host = rest.partition("@")
    if at and not any(c in user for c in "/?#[]"):
        return unquote(user), None, host
    return "", None, rest


def _unparsable(text: str) -> str:
    """An address that cannot be parsed as may be shown: its scheme, and what follows the
    last ``@`` if it has one (never what might be credentials)."""
    scheme, _, rest = text.partition("://")
    return f"{scheme}://***@{rest.rpartition('@')[2]}" if "@" in rest else f"{scheme}://***"


def scrub(text: str, url: DbUrl | None) -> str:
    """``text`` (an error message) with the password of ``url`` and any address in it
    masked."""
    if url is not None and url.password:
        for secret in {url.password, quote(url.password, safe="")}:
            text = text.replace(secret, "***")
    return re.sub(r"postgres(?:ql)?://[^\s'\"]+", lambda m: mask(m.group(0)), text)


def parse(text: str) -> DbUrl:
    """An address as :class:`DbUrl`; :class:`UrlError` (address masked) if it is not one.

    ``sqlite:///PATH``: PATH relative to the working folder (``sqlite:////abs/file`` for
    an absolute one, as SQLAlchemy writes them). ``postgresql://`` (or ``postgres://``):
    libpq's URI, query options (``sslmode``, ``connect_timeout``...) included."""
    scheme, sep, rest = text.partition("://")
    kind = SCHEMES.get(scheme.lower().split("+")[0]) if sep else None
    if kind is None:
        raise UrlError(
            f"--db {mask(text)!r}: give sqlite:///PATH or postgresql://USER@HOST[:PORT]/DB"
        )
    if kind == "sqlite":
        if not rest.startswith("/") or rest == "/":
            raise UrlError(f"--db {mask(text)!r}: a SQLite address is sqlite:///PATH")
        return DbUrl("sqlite", text, Path(rest[1:]))
    user, password, rest = _split(text)
    try:
        parts = urlsplit(f"{scheme}://{rest}")
        parts.port  # noqa: B018 -- raises ValueError for a port that is not a number
    except ValueError:  # its message quotes the address's parts: not shown
        raise UrlError(
            f"--db {_unparsable(text)!r}: not a valid address (HOST[:PORT] with a numeric "
            "port; percent-encode the user, or put the password in ~/.pgpass)"
        ) from None
    if not parts.path.strip("/"):
        raise UrlError(f"--db {mask(text)!r}: name the database (postgresql://HOST/DB)")
    if user or password is not None:
        # libpq stops user info at the first ``@`` or ``/``: give it the address as parsed
        # here, user and password percent-encoded (no password: libpq reads $PGPASSWORD
        # or ~/.pgpass)
        info = quote(user, safe="") + (f":{quote(password, safe='')}" if password else "")
        text = f"{scheme}://{info}@{rest}"
    return DbUrl("postgresql", text, None, password or "")


def default(root: Path) -> DbUrl:
    """The runs folder's own index, ``<root>/index.sqlite``."""
    path = root / INDEX
    return DbUrl("sqlite", f"sqlite:///{path}", path)


def resolve(given: str | None, root: Path) -> DbUrl:
    """``--db`` if given, else ``$VALVEBENCH_DB``, else the runs folder's index."""
    text = given or os.environ.get(ENV) or ""
    return parse(text) if text else default(root)
