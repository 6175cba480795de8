"""A PostgreSQL server of its own in a temporary directory, for the tests, the
benchmark and a demo central: ``initdb``, ``pg_ctl start`` on 127.0.0.1 with
password (SCRAM) authentication only, ``pg_ctl stop`` and the directory removed.

It runs the Debian ``postgresql`` binaries (``scripts/test`` installs them when
they are missing). PostgreSQL refuses to run as root: when we are root the
server runs as the ``postgres`` system user the Debian package creates.
"""

from __future__ import annotations

import glob
import os
import secrets
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

OWNER = "wim_owner"


def find_bin_dir() -> Path | None:
    """The directory of ``initdb`` and ``pg_ctl``: on PATH, else Debian's newest."""
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    dirs = sorted(glob.glob("/usr/lib/postgresql/*/bin"),
                  key=lambda d: int(Path(d).parent.name) if Path(d).parent.name.isdigit() else 0)
    return Path(dirs[-1]) if dirs else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PostgresServer:
    """A throw-away cluster; ``dsn(user, password)`` to connect. Use as a context manager."""

    def __init__(self) -> None:
        bin_dir = find_bin_dir()
        if bin_dir is None:
            raise RuntimeError("PostgreSQL is not installed (initdb not found): "
                               "apt-get install postgresql")
        self.bin_dir = bin_dir
        self.owner_password = secrets.token_hex(16)
        self.port = _free_port()
        # Under /tmp itself: the server's user must reach it (pytest's tmp is root-only).
        self.root = Path(tempfile.mkdtemp(prefix="wim-pg-"))
        self.data = self.root / "data"
        self._as_user: list[str] = []
        if os.geteuid() == 0:
            self._as_user = ["runuser", "-u", "postgres", "--"]
            shutil.chown(self.root, "postgres", "postgres")

    def _run(self, *argv: str) -> None:
        subprocess.run([*self._as_user, *argv], check=True, capture_output=True, text=True)

    def start(self) -> PostgresServer:
        pwfile = self.root / "pw"
        pwfile.write_text(self.owner_password + "\n")
        if self._as_user:
            shutil.chown(pwfile, "postgres", "postgres")
        self._run(str(self.bin_dir / "initdb"), "-D", str(self.data), "-U", OWNER,
                  "--pwfile", str(pwfile), "--auth=scram-sha-256", "-E", "UTF8",
                  "--no-instructions")
        pwfile.unlink()
        with open(self.data / "postgresql.conf", "a") as conf:
            conf.write(f"listen_addresses = '127.0.0.1'\nport = {self.port}\n"
                       f"unix_socket_directories = '{self.root}'\nfsync = on\n"
                       "max_connections = 200\n")
        (self.data / "pg_hba.conf").write_text(
            "host all all 127.0.0.1/32 scram-sha-256\n")
        self._run(str(self.bin_dir / "pg_ctl"), "-D", str(self.data), "-l",
                  str(self.root / "server.log"), "-w", "-t", "60", "start")
        return self

    def stop(self) -> None:
        if self.data.exists():
            ctl = [*self._as_user, str(self.bin_dir / "pg_ctl"), "-D", str(self.data)]
            done = subprocess.run([*ctl, "-m", "fast", "-w", "-t", "120", "stop"],
                                  capture_output=True)
            if done.returncode != 0 and (self.data / "postmaster.pid").exists():
                # Still up after two minutes (a loaded machine): stop it without a checkpoint.
                subprocess.run([*ctl, "-m", "immediate", "-w", "stop"], capture_output=True)
        shutil.rmtree(self.root, ignore_errors=True)

    def dsn(self, user: str = OWNER, password: str | None = None, dbname: str = "postgres"
            ) -> str:
        pw = self.owner_password if password is None else password
        return (f"host=127.0.0.1 port={self.port} dbname={dbname} user={user} "
                f"password={pw} connect_timeout=10")

    def __enter__(self) -> PostgresServer:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()
