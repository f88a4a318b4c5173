"""Where installed things are: executables, config presets, message definitions.

Looked up the way ROS 2 looks them up (the ament index on AMENT_PREFIX_PATH),
with the development venv as the fallback: the pip wheels of ROS 2 put their
share/ under sys.prefix without setting AMENT_PREFIX_PATH, and the editable
install of this package puts its console scripts in <sys.prefix>/lib/smartbeam_ros/.
No rclpy import; ament_index_python is imported only when asked for a share directory.
"""
from __future__ import annotations

import os
import shutil
import sys

from .params import ConfigError, read_yaml

PACKAGE = 'smartbeam_ros'


def ensure_ament_prefix() -> None:
    """The wheels do not set AMENT_PREFIX_PATH; their share/ is under sys.prefix."""
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)


def find_executable(name: str) -> str:
    """``<prefix>/lib/smartbeam_ros/<name>`` as ``ros2 run smartbeam_ros <name>`` finds it:
    the first prefix on AMENT_PREFIX_PATH whose ament index lists the package, then
    the venv's lib/smartbeam_ros, then PATH."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in prefixes:
        marker = os.path.join(prefix, 'share', 'ament_index', 'resource_index', 'packages', PACKAGE)
        exe = os.path.join(prefix, 'lib', PACKAGE, name)
        if os.path.isfile(marker) and os.access(exe, os.X_OK):
            return exe
    exe = os.path.join(sys.prefix, 'lib', PACKAGE, name)
    if os.access(exe, os.X_OK):
        return exe
    found = shutil.which(name)
    if found:
        return found
    raise ConfigError(f'executable {name} of {PACKAGE} not found (looked in AMENT_PREFIX_PATH '
                      f'and {os.path.join(sys.prefix, "lib", PACKAGE)}); install the package first')


def share_dir(package: str) -> str | None:
    """share/<package> of an installed ROS package, or None."""
    ensure_ament_prefix()
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory(package)
    except (ImportError, LookupError, ValueError):
        fallback = os.path.join(sys.prefix, 'share', package)
        return fallback if os.path.isdir(fallback) else None


def repo_config_dir() -> str | None:
    """config/ of the source tree this module was imported from, if it is one."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = os.path.join(root, 'config')
    if os.path.isdir(cfg) and os.path.isfile(os.path.join(root, 'package.xml')):
        return cfg
    return None


def share_config_dir() -> str | None:
    """share/smartbeam_ros/config of an installed package (ament index), if any."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory(PACKAGE), 'config')
    except Exception:  # noqa: BLE001 - no AMENT_PREFIX_PATH, not installed, no ament_index
        return None
    return path if os.path.isdir(path) else None


def config_dir() -> str:
    """Where the presets and studies are.

    The source tree's config/ when this package is imported from a checkout
    (the development venv's editable install, a colcon --symlink-install),
    because an installed copy may be older than the files being edited;
    otherwise the installed share/smartbeam_ros/config found through the
    ament index (colcon build, a full ROS 2 install).
    """
    for path in (repo_config_dir(), share_config_dir()):
        if path:
            return path
    raise ConfigError('config directory of smartbeam_ros not found (neither config/ next to the '
                      'package nor share/smartbeam_ros/config on AMENT_PREFIX_PATH)')


FASTDDS_PROFILE_VARS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def with_fastdds_profile(env) -> None:
    """Give ``env`` (a dict, or os.environ) the project's Fast DDS profile (config/fastdds.xml:
    20 ms heartbeats) unless it names a profile of its own."""
    if any(env.get(name) for name in FASTDDS_PROFILE_VARS):
        return
    try:
        path = os.path.join(config_dir(), 'fastdds.xml')
    except ConfigError:
        return
    if os.path.isfile(path):
        env['FASTDDS_DEFAULT_PROFILES_FILE'] = path


def preset_names(prefix: str, dirs=()) -> list[str]:
    """Names of the ``<prefix><name>.yaml`` files in ``dirs`` and the config directory."""
    names = set()
    for d in list(dirs) + [config_dir()]:
        try:
            entries = os.listdir(d)
        except OSError:
            continue
        for f in entries:
            if f.startswith(prefix) and f.endswith('.yaml'):
                names.add(f[len(prefix):-len('.yaml')])
    return sorted(names)


def preset_file(prefix: str, name: str) -> str:
    """The config directory's ``<prefix><name>.yaml``, or a ConfigError listing the allowed names."""
    path = os.path.join(config_dir(), f'{prefix}{name}.yaml')
    if not os.path.isfile(path):
        raise ConfigError(f'{prefix.rstrip("_")} preset {name!r} is unknown; allowed: one of '
                          + ', '.join(preset_names(prefix)))
    return path


# Fast DDS maps a domain to UDP ports 7400 + 250 d + ...: above 232 they pass 65535 and the
# participant cannot start (ROS 2 recommends 0-101 on Linux, clear of the ephemeral ports).
MAX_DOMAIN_ID = 232


def check_domain_id(domain_id, where: str = '--domain-id') -> int | None:
    """A usable ROS domain id (or None: the environment's); ConfigError otherwise."""
    from .params import ConfigError
    if domain_id is None or domain_id == '':
        return None
    try:
        value = int(domain_id)
    except (TypeError, ValueError):
        value = None
    if value is None or str(value) != str(domain_id).strip() or not 0 <= value <= MAX_DOMAIN_ID:
        raise ConfigError(f'{where} {domain_id!r} is invalid; allowed: an integer 0-{MAX_DOMAIN_ID} '
                          '(0-101 recommended)')
    return value
def find_definition(prefix: str, kind: str, name_or_path: str) -> str:
    """A definition file (a study, a sweep) from a name (config/<prefix><name>.yaml) or a
    path; ConfigError naming the kind and the names there are."""
    text = str(name_or_path)
    if os.path.isfile(text):
        return os.path.abspath(text)
    names = ', '.join(preset_names(prefix))
    if os.sep in text or text.endswith(('.yaml', '.yml')):
        raise ConfigError(f'{kind} file {text} not found; allowed: a {kind} name ({names}) or an '
                          f'existing {kind} file')
    path = os.path.join(config_dir(), f'{prefix}{text}.yaml')
    if os.path.isfile(path):
        return path
    raise ConfigError(f'{kind} {text!r} is unknown; allowed: one of {names}, or a {kind} file path')


def find_param_file(name: str, dirs, what: str) -> str:
    """A parameter file named in a definition: an absolute path, or the first of ``dirs``
    that has it (ConfigError naming ``what`` and where it looked)."""
    if os.path.isabs(name):
        if os.path.isfile(name):
            return name
        raise ConfigError(f'{what}: parameter file {name} not found')
    for d in dirs:
        p = os.path.join(d, name)
        if os.path.isfile(p):
            return os.path.abspath(p)
    raise ConfigError(f'{what}: parameter file {name} not found (looked in {", ".join(dirs)})')


def check_keys(d: dict, allowed, what: str) -> None:
    """Unknown keys are errors (a typo must not silently change a study or a sweep)."""
    extra = sorted(set(map(str, d)) - set(allowed))
    if extra:
        raise ConfigError(f'{what}: unknown key {extra[0]!r}; allowed: ' + ', '.join(allowed))


def read_definition(path: str, key: str, allowed, prefix: str) -> tuple[dict, str, str]:
    """A study or sweep file: (its ``key`` section with only ``allowed`` keys, the file named
    for messages, its name: the section's ``name`` or the file name without ``prefix``)."""
    where = f'{key} file {path}'
    doc = read_yaml(path, where)
    if not isinstance(doc, dict) or not isinstance(doc.get(key), dict):
        raise ConfigError(f'{where}: expected a mapping with a "{key}" key '
                          f'(see smartbeam_ros/{key}/spec.py)')
    check_keys(doc, (key,), where)
    section = doc[key]
    check_keys(section, allowed, where)
    stem = os.path.splitext(os.path.basename(path))[0]
    name = str(section.get('name') or (stem[len(prefix):] if stem.startswith(prefix) else stem))
    return section, where, name
