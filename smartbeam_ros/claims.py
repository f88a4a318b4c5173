"""One node of a name per ROS domain on this machine (ROS-free: the nodes claim, the
launcher reads who holds a claim).

ROS 2 does not refuse a second node of the same name: two ``smartbeam up`` on one domain
both said "graph up", and then every run on it failed (two controllers driving one beam)
or, worse, a parameter set or a lifecycle change went to whichever twin answered first.
Discovery cannot tell in time (on this machine a new node saw the running ones after 0.1 to
2.6 s), so each node claims its fully qualified name in its domain with a lock file the
kernel releases when the process ends, however it ends: the second one refuses to start,
before it has a single data endpoint. Nodes on other machines share no lock; for them the
plant's and the nodes' own peer checks (two publishers claiming one peer) remain.
"""
from __future__ import annotations

import fcntl
import os
from urllib.parse import quote

from .params import ConfigError

LOCKS_ENV = 'SMARTBEAM_NODE_LOCKS'
DEFAULT_LOCKS = '/tmp/smartbeam_ros_nodes'   # shared by every user: DDS on localhost is too

_HELD: list = []   # the claims of this process, open for its whole life


def locks_dir() -> str:
    return os.environ.get(LOCKS_ENV) or DEFAULT_LOCKS


def _path(where: str, domain: int, name: str) -> str:
    return os.path.join(where, f'domain{domain}{quote(name, safe="")}.lock')


def claim_name(domain: int, name: str, warn) -> None:
    """Claim the fully qualified node ``name`` in ROS ``domain`` for this process's life;
    ConfigError when a live process on this machine holds it. Where the claim cannot be made
    at all (no usable lock directory), ``warn`` says so and the node runs on unchecked."""
    where = locks_dir()
    path = _path(where, domain, name)
    try:
        if not os.path.isdir(where):
            os.makedirs(where, exist_ok=True)
            os.chmod(where, 0o1777)   # every user's nodes claim here, none removes another's
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            if os.fstat(fd).st_uid == os.getuid():
                os.fchmod(fd, 0o666)   # past the umask: another user's node claims it later
        except PermissionError:
            fd = os.open(path, os.O_RDONLY)   # another user's file: a lock needs no write access
    except OSError as exc:
        warn(f'{name}: cannot claim its name in ROS domain {domain} ({exc.strerror}: {path}); '
             f'a second {name} in this domain would not be refused')
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors='replace').strip()
        os.close(fd)
        raise ConfigError(
            f'another {name} is running in ROS domain {domain} on this machine'
            + (f' (pid {holder})' if holder else '')
            + f'; allowed: one {name} per domain: stop that one, or start this one with another '
            'ROS_DOMAIN_ID (--domain-id) or another name (--ros-args -r __node:=NAME)') from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
    except OSError:
        pass   # read-only (another user's file): the claim holds, only the pid is not named
    _HELD.append(fd)


def holder_pid(domain: int, name: str) -> int | None:
    """The pid that last claimed ``name`` in ``domain`` (it may have ended since), or None."""
    try:
        with open(_path(locks_dir(), domain, name), encoding='ascii', errors='replace') as f:
            text = f.read(32).strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def claims_possible() -> bool:
    """Whether nodes here can claim their names (the lock directory is usable)."""
    where = locks_dir()
    return os.access(where, os.W_OK | os.X_OK) if os.path.isdir(where) else \
        os.access(os.path.dirname(where) or '.', os.W_OK | os.X_OK)
