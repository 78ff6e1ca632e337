"""``lbds devices``: the USB serial adapters and USB3 Vision cameras here, as rig-file lines."""

from lbds.acquire.usb_discovery import UsbDevice, usb_devices
from lbds.tools.cli.app import app, console


def rig_lines(device: UsbDevice) -> list[str]:
    """A device as the lines of a rig file's device entry, with a comment naming it."""
    name = " ".join(part for part in (device.manufacturer, device.product) if part) or "(unnamed)"
    ids = f"{device.vendor_id}:{device.product_id}"
    serial = f", serial {device.serial}" if device.serial else ""
    if device.kind == "usb3vision":
        return [
            f"# {name} ({ids}{serial}): a USB3 Vision camera",
            "backend: aravis",
            f'device: "{device.aravis_id}"   # as Aravis names it: check with arv-tool-0.8',
        ]
    stable = "" if device.by_id else "   # no /dev/serial/by-id link: the name may change"
    return [f"# {name} ({ids}{serial}): a serial adapter", f"port: {device.port}{stable}"]


@app.command("devices")
def devices_command() -> None:
    """List the USB serial adapters and USB3 Vision cameras, as lines for a rig file.

    GigE Vision cameras are on the network, not the USB: arv-tool-0.8 lists them.
    """
    found = usb_devices()
    if not found:
        console.print(
            "no USB serial adapter or USB3 Vision camera found (GigE Vision cameras: arv-tool-0.8)",
            highlight=False,
            soft_wrap=True,
        )
        return
    for device in found:
        console.print(
            "\n".join(rig_lines(device)) + "\n", highlight=False, markup=False, soft_wrap=True
        )
