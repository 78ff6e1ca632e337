"""Acquisition: devices to one recording.

Device codecs (bytes ⇄ samples) apart from their transports (serial ports, UDP, GenICam), backends
behind one small interface with a registry by name (:mod:`.device`, :mod:`.backends`), rig files
(:mod:`.rig`), the recorder that owns the MCAP file (:mod:`.recorder`), and the virtual rig
(:mod:`.virtual_rig`) with its emulators as virtual devices beside the real ones. Imports only
:mod:`lbds.schemas`.
"""
