"""Servers the fleet tests share: one PostgreSQL cluster of their own for the session
(started from nothing in a temporary directory, stopped at the end), a CA."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from wim_fleet.certs import CertAuthority
from wim_fleet.pgserver import PostgresServer, find_bin_dir


@pytest.fixture(scope="session")
def pg() -> Iterator[PostgresServer]:
    if find_bin_dir() is None:
        pytest.fail("PostgreSQL is not installed: ./scripts/test installs it (apt-get)")
    with PostgresServer() as server:
        yield server


@pytest.fixture
def fresh_db(pg: PostgresServer) -> Iterator[str]:
    """The owner's DSN of a new, empty database."""
    import uuid

    import psycopg

    name = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(pg.dsn(), autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name}")
    yield pg.dsn(dbname=name)


@pytest.fixture(scope="session")
def ca(tmp_path_factory: pytest.TempPathFactory) -> CertAuthority:
    return CertAuthority(Path(tmp_path_factory.mktemp("ca")))


@pytest.fixture
def endpoint() -> str:
    """A TLS endpoint on a free loopback port, for a zenoh router."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tls/localhost:{s.getsockname()[1]}"
