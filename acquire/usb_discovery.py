"""The USB devices a rig file can name: serial adapters and USB3 Vision cameras (``lbds devices``).

Read from Linux's sysfs (``/sys/bus/usb/devices``), which needs no USB library and no
permissions: a device's vendor and product ids, its manufacturer, product and serial strings,
and, for a serial adapter, the tty its interface made (``ttyUSB0``, ``ttyACM0``) with the stable
``/dev/serial/by-id/`` link that points at it (a rig file should name that link: ``ttyUSB0``
and ``ttyUSB1`` swap between boots, the by-id path does not). A USB3 Vision camera is an
interface of class 0xEF (miscellaneous), subclass 0x05 (the USB3 Vision specification);
Aravis names such a camera ``Vendor-Model-Serial`` from its GenICam registers, which are
usually, not always, the USB strings (``arv-tool-0.8`` lists them).
"""

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

log = logging.getLogger(__name__)

SYSFS_USB = Path("/sys/bus/usb/devices")
SERIAL_BY_ID = Path("/dev/serial/by-id")
#: bInterfaceClass and bInterfaceSubClass of a USB3 Vision control interface.
USB3_VISION_CLASS = ("ef", "05")

DeviceKind = Literal["serial", "usb3vision"]


@dataclass(frozen=True)
class UsbDevice:
    """One USB serial adapter or camera.

    Attributes:
        kind: ``serial`` (a tty) or ``usb3vision`` (a camera).
        vendor_id: the USB vendor id, four hex digits.
        product_id: the USB product id, four hex digits.
        manufacturer: the device's manufacturer string ("" if it has none).
        product: the device's product string.
        serial: the device's serial number string.
        tty: ``/dev/ttyUSB0`` and the like (serial adapters), else None.
        by_id: the ``/dev/serial/by-id/`` link to ``tty``, if udev made one.
    """

    kind: DeviceKind
    vendor_id: str
    product_id: str
    manufacturer: str
    product: str
    serial: str
    tty: str | None = None
    by_id: str | None = None

    @property
    def port(self) -> str | None:
        """What a rig file's ``port:`` should say: the by-id link, else the tty."""
        return self.by_id or self.tty

    @property
    def aravis_id(self) -> str:
        """Aravis's usual ``Vendor-Model-Serial`` id of a camera, from its USB strings."""
        return "-".join(part for part in (self.manufacturer, self.product, self.serial) if part)


def _attribute(folder: Path, name: str) -> str:
    try:
        return (folder / name).read_text(errors="replace").strip()
    except OSError:
        return ""


def _ttys(interface: Path) -> list[str]:
    """The ttys an interface made: ``ttyUSB0`` (usb-serial) or ``tty/ttyACM0`` (cdc-acm)."""
    found = [p.name for p in interface.glob("ttyUSB*")]
    found += [p.name for p in interface.glob("tty/tty*")]
    return sorted(found)


def _by_id_links(by_id: Path) -> dict[str, str]:
    """tty name → its ``/dev/serial/by-id/`` link."""
    links: dict[str, str] = {}
    if not by_id.is_dir():
        return links
    for link in sorted(by_id.iterdir()):
        try:
            links[Path(link.resolve()).name] = str(link)
        except OSError:
            continue
    return links


def usb_devices(*, sysfs: Path = SYSFS_USB, by_id: Path = SERIAL_BY_ID) -> list[UsbDevice]:
    """Every serial adapter and USB3 Vision camera on the USB buses, in bus order.

    Args:
        sysfs: the folder of USB devices and interfaces (``/sys/bus/usb/devices``).
        by_id: the folder of udev's stable serial links (``/dev/serial/by-id``).

    Returns:
        One entry per tty of a serial adapter (a dual adapter gives two) and per camera; empty
        where the machine has no USB (or sysfs is not mounted).
    """
    if not sysfs.is_dir():
        log.info("%s: not here; no USB devices to list", sysfs)
        return []
    links = _by_id_links(by_id)
    found: list[UsbDevice] = []
    for device in sorted(sysfs.iterdir()):
        if ":" in device.name or not (device / "idVendor").is_file():
            continue  # an interface, or a root hub's odd entry
        identity = {
            "vendor_id": _attribute(device, "idVendor"),
            "product_id": _attribute(device, "idProduct"),
            "manufacturer": _attribute(device, "manufacturer"),
            "product": _attribute(device, "product"),
            "serial": _attribute(device, "serial"),
        }
        camera = False
        for interface in sorted(sysfs.glob(f"{device.name}:*")):
            kind = (
                _attribute(interface, "bInterfaceClass"),
                _attribute(interface, "bInterfaceSubClass"),
            )
            camera = camera or kind == USB3_VISION_CLASS
            for tty in _ttys(interface):
                found.append(
                    UsbDevice("serial", tty=f"/dev/{tty}", by_id=links.get(tty), **identity)
                )
        if camera:
            found.append(UsbDevice("usb3vision", **identity))
    return found
