"""Import every device backend so that each registers its name (see ``device.register``).

Backends import their heavy or optional libraries (Aravis, Harvesters) only when opened, so this
module loads on any machine.
"""

import importlib
import logging

log = logging.getLogger(__name__)

MODULES = (
    "lbds.acquire.fog",
    "lbds.acquire.gx1",
    "lbds.acquire.natnet_client",
    "lbds.acquire.aravis_camera",
    "lbds.acquire.harvesters_camera",
    "lbds.acquire.virtual_camera",
)


def load_all() -> None:
    """Register every backend module that is present."""
    for module in MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
            log.debug("backend module %s is not part of this install", module)
