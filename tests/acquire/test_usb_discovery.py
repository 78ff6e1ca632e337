"""``lbds devices``: serial adapters and USB3 Vision cameras read from a sysfs-shaped tree.

This machine has no USB devices, so the tree is built here in the layout Linux gives: a folder
per device (``1-1``) with its id and string attributes, a folder per interface (``1-1:1.0``) with
its class and the tty it made, and udev's ``/dev/serial/by-id`` links.
"""

import subprocess
import sys
from pathlib import Path

from lbds.acquire.usb_discovery import usb_devices
from lbds.tools.cli.devices import rig_lines

LBDS = str(Path(sys.executable).with_name("lbds"))


def _device(sysfs: Path, name: str, **attributes: str) -> Path:
    folder = sysfs / name
    folder.mkdir(parents=True)
    for key, value in attributes.items():
        (folder / key).write_text(value + "\n")
    return folder


def _rig(tmp_path: Path) -> tuple[Path, Path]:
    sysfs, by_id, dev = tmp_path / "sys", tmp_path / "by-id", tmp_path / "dev"
    by_id.mkdir()
    dev.mkdir()
    _device(sysfs, "usb1", idVendor="1d6b", idProduct="0002", product="EHCI Host Controller")
    ftdi = dict(idVendor="0403", idProduct="6010", manufacturer="FTDI", serial="FT5XQ2")
    _device(sysfs, "1-1", product="Dual RS232-HS", **ftdi)
    for k in (0, 1):  # a dual adapter: the FOG and the GX1 on one cable
        interface = _device(sysfs, f"1-1:1.{k}", bInterfaceClass="ff", bInterfaceSubClass="ff")
        (interface / f"ttyUSB{k}").mkdir()
        (dev / f"ttyUSB{k}").touch()
        link = by_id / f"usb-FTDI_Dual_RS232-HS_FT5XQ2-if0{k}-port0"
        link.symlink_to(dev / f"ttyUSB{k}")
    _device(sysfs, "1-2", idVendor="2341", idProduct="0043", manufacturer="Arduino", serial="A1")
    acm = _device(sysfs, "1-2:1.0", bInterfaceClass="02", bInterfaceSubClass="02")
    (acm / "tty" / "ttyACM0").mkdir(parents=True)  # no by-id link for this one
    camera = dict(idVendor="2676", idProduct="ba02", manufacturer="Basler", serial="24512345")
    _device(sysfs, "2-1", product="acA1300-200um", **camera)
    _device(sysfs, "2-1:1.0", bInterfaceClass="ef", bInterfaceSubClass="05")
    _device(sysfs, "2-1:1.1", bInterfaceClass="ef", bInterfaceSubClass="05")
    return sysfs, by_id


def test_serial_adapters_and_cameras_are_found_with_their_stable_names(tmp_path: Path) -> None:
    sysfs, by_id = _rig(tmp_path)
    found = usb_devices(sysfs=sysfs, by_id=by_id)
    assert [(d.kind, d.tty) for d in found] == [
        ("serial", "/dev/ttyUSB0"),
        ("serial", "/dev/ttyUSB1"),
        ("serial", "/dev/ttyACM0"),
        ("usb3vision", None),
    ]
    fog, imu, arduino, camera = found
    assert fog.port == str(by_id / "usb-FTDI_Dual_RS232-HS_FT5XQ2-if00-port0")
    assert imu.port == str(by_id / "usb-FTDI_Dual_RS232-HS_FT5XQ2-if01-port0")
    assert (fog.vendor_id, fog.product_id, fog.serial) == ("0403", "6010", "FT5XQ2")
    assert arduino.by_id is None and arduino.port == "/dev/ttyACM0"
    assert camera.aravis_id == "Basler-acA1300-200um-24512345"
    assert rig_lines(camera)[1:] == [
        "backend: aravis",
        'device: "Basler-acA1300-200um-24512345"   # as Aravis names it: check with arv-tool-0.8',
    ]
    assert rig_lines(fog)[1] == f"port: {fog.port}"
    assert "may change" in rig_lines(arduino)[1]


def test_no_usb_is_an_empty_list_and_a_plain_line(tmp_path: Path) -> None:
    assert usb_devices(sysfs=tmp_path / "absent", by_id=tmp_path / "absent") == []
    result = subprocess.run([LBDS, "devices"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    # this machine's own USB (none in CI's VM): either devices as rig lines or the one line
    assert result.stdout.startswith(("# ", "no USB serial adapter or USB3 Vision camera found"))
