"""Errors as notifications in the page: the user reads a message, the server keeps running."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterable, Iterator

import viser

from planner import FlybyError

log = logging.getLogger("flyby.studio")


def message_of(exc: BaseException) -> tuple[str, str]:
    """Title and body shown for an exception: the message of a FlybyError, a summary otherwise."""
    if isinstance(exc, FlybyError):
        return "Cannot do that", str(exc)
    return "Something went wrong", f"{type(exc).__name__}: {exc}. The studio is still running."


def notify(clients: Iterable[viser.ClientHandle], title: str, body: str, *, error: bool = False) -> None:
    """Show a notification in each of ``clients``' pages."""
    for client in clients:
        client.add_notification(title, body, color="red" if error else None,
                                auto_close_seconds=None if error else 4.0)


def report(clients: Iterable[viser.ClientHandle], exc: BaseException) -> None:
    """Notify about an exception; unexpected ones also go to the server log with their traceback."""
    if not isinstance(exc, FlybyError):
        log.error("unexpected error in the studio", exc_info=exc)
    title, body = message_of(exc)
    notify(clients, title, body, error=True)


@contextlib.contextmanager
def errors_to(client: viser.ClientHandle | None, server: viser.ViserServer | None = None) -> Iterator[None]:
    """Turn any exception in the block into a notification for ``client`` (if None: for every
    client of ``server``)."""
    try:
        yield
    except Exception as exc:  # noqa: BLE001 - every error becomes a message, never a traceback
        if client is not None:
            report([client], exc)
        else:
            report(server.get_clients().values() if server else (), exc)
