"""A real PostgreSQL server for the database tests and the benchmark: the one
``$VALVEBENCH_TEST_PG`` names (an admin URL; ``.ci/run`` starts a throw-away cluster and
sets it), else a throw-away cluster of our own when PostgreSQL's binaries are here
(``initdb``/``pg_ctl`` on the PATH or in ``/usr/lib/postgresql/*/bin``): initdb into a
temporary folder as an unprivileged user (``nobody`` when we are root), password
authentication over TCP on a free loopback port, removed at the end. Else the tests skip,
saying why.

``$VALVEBENCH_TEST_PGDATA``, ``$VALVEBENCH_TEST_PGUSER`` and ``$VALVEBENCH_TEST_PGBIN``
(the cluster's folder, its OS user, the binaries' folder) let a test stop and restart an
outside cluster; without them such a test starts a cluster of its own.
"""

from __future__ import annotations

import glob
import os
import secrets
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

ENV = "VALVEBENCH_TEST_PG"


def pg_bin() -> Path | None:
    """The folder of initdb and pg_ctl, or None."""
    found = shutil.which("initdb")
    if found and shutil.which("pg_ctl"):
        return Path(found).parent
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if (Path(d) / "initdb").exists() and (Path(d) / "pg_ctl").exists():
            return Path(d)
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class PgServer:
    """A server: ``admin`` (URL of its ``postgres`` database, password included),
    and, when we can stop and start it, its folder, OS user and binaries."""

    admin: str
    data: Path | None = None
    os_user: str | None = None
    bindir: Path | None = None
    port: int = 0
    own: bool = False

    @property
    def password(self) -> str:
        return urlsplit(self.admin).password or ""

    def url(self, database: str) -> str:
        p = urlsplit(self.admin)
        return urlunsplit((p.scheme, p.netloc, f"/{database}", p.query, ""))

    def create_db(self, prefix: str = "vb") -> str:
        """A new, empty database; its URL."""
        import psycopg

        name = f"{prefix}_{secrets.token_hex(4)}"
        with psycopg.connect(self.admin, autocommit=True) as c:
            c.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    @property
    def can_restart(self) -> bool:
        return self.data is not None and self.bindir is not None

    def _ctl(self, *args: str, timeout: float = 60) -> None:
        assert self.data is not None and self.bindir is not None
        cmd = [str(self.bindir / "pg_ctl"), "-D", str(self.data), *args]
        if self.os_user and os.geteuid() == 0:
            cmd = ["runuser", "-u", self.os_user, "--", *cmd]
        subprocess.run(cmd, check=True, capture_output=True, timeout=timeout, cwd="/tmp")

    def stop(self) -> None:
        """Stop the server at once (connections are cut)."""
        self._ctl("-m", "immediate", "-w", "stop")

    def restart(self) -> None:
        """``pg_ctl restart`` (fast: open connections are cut, committed data kept)."""
        self._ctl("-m", "fast", "-w", "-t", "60", "-l", str(self.data / "server.log"), "restart")
        wait_ready(self.admin)

    def start(self) -> None:
        self._ctl("-w", "-t", "60", "-l", str(self.data / "server.log"), "start")
        wait_ready(self.admin)

    def remove(self) -> None:
        """Stop our own cluster and remove its folder."""
        if not self.own or self.data is None:
            return
        try:
            self._ctl("-m", "immediate", "-w", "stop")
        except (subprocess.SubprocessError, OSError):
            pass
        shutil.rmtree(self.data.parent, ignore_errors=True)


def wait_ready(url: str, timeout: float = 30) -> None:
    import psycopg

    t0 = time.monotonic()
    while True:
        try:
            with psycopg.connect(url, connect_timeout=2):
                return
        except psycopg.OperationalError:
            if time.monotonic() - t0 > timeout:
                raise
            time.sleep(0.1)


def from_env() -> PgServer | None:
    url = os.environ.get(ENV)
    if not url:
        return None
    data = os.environ.get("VALVEBENCH_TEST_PGDATA")
    bindir = os.environ.get("VALVEBENCH_TEST_PGBIN")
    return PgServer(
        url,
        Path(data) if data else None,
        os.environ.get("VALVEBENCH_TEST_PGUSER") or None,
        Path(bindir) if bindir else pg_bin() if data else None,
    )


def start_cluster(settings: dict[str, str] | None = None) -> PgServer:
    """A throw-away cluster of our own (RuntimeError saying why if it cannot start).
    ``settings``: server settings (``fsync=off`` for tests)."""
    bindir = pg_bin()
    if bindir is None:
        raise RuntimeError("no PostgreSQL binaries (initdb, pg_ctl) here")
    root = Path(tempfile.mkdtemp(prefix="valvebench-pg-"))
    user = None
    if os.geteuid() == 0:
        user = "nobody"
        shutil.chown(root, user)
    data = root / "data"
    password = secrets.token_urlsafe(12)
    pwfile = root / "pw"
    pwfile.write_text(password)
    if user:
        shutil.chown(pwfile, user)
    port = free_port()
    server = PgServer(
        f"postgresql://bench:{password}@127.0.0.1:{port}/postgres", data, user, bindir, port, True
    )

    def run(cmd: list[str]) -> None:
        if user:
            cmd = ["runuser", "-u", user, "--", *cmd]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd="/tmp")
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: {r.stderr[-800:]}")

    try:
        run(
            [
                str(bindir / "initdb"),
                "-D",
                str(data),
                "-U",
                "bench",
                f"--pwfile={pwfile}",
                "--auth-local=trust",
                "--auth-host=scram-sha-256",
                "-E",
                "UTF8",
                "--locale=C",
            ]
        )
        options = {
            "port": str(port),
            "listen_addresses": "127.0.0.1",
            "unix_socket_directories": str(root),
            **(settings or {}),
        }
        with open(data / "postgresql.conf", "a") as f:
            for k, v in options.items():
                f.write(f"{k} = '{v}'\n")
        server.start()
    except BaseException:
        server.remove()
        raise
    return server


_shared: PgServer | None = None


def shared_server() -> PgServer:
    """The server of ``$VALVEBENCH_TEST_PG``, else one throw-away cluster for this test
    process (fsync off: it is thrown away), removed when the process ends. RuntimeError
    (the reason to skip) when there is neither."""
    import atexit

    global _shared
    if _shared is None:
        server = from_env()
        if server is None:
            server = start_cluster({"fsync": "off", "synchronous_commit": "off"})
            atexit.register(server.remove)
        else:
            wait_ready(server.admin, timeout=10)  # set but not there: an error, not a skip
        _shared = server
    return _shared
