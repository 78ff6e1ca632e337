# Wire frame of the Fizoptika VG941-3MD fibre-optic gyro as lbds reads it (thesis §4.4:
# 600 Hz Euler angles over RS232 at 115200 baud, 8N1).
#
# Fizoptika does not publish this unit's frame format. This file declares the one lbds uses (the
# virtual rig and the emulator send it); an owner of a real unit edits this file to match the
# unit's documentation, not the code. Budget: 17 bytes x 10 bits x 600 Hz = 102 000 bit/s, which
# fits 115 200 baud with 11 % to spare.
name: fog_vg941_3md
baud: 115200
rate_hz: 600
byte_order: little            # of every multi-byte field below
sync: [0xAA, 0x55]            # frame start; the parser resynchronises on it after garbage
fields:                       # in wire order, after the sync bytes
  - {name: counter, type: u16}                       # sample counter, wraps at 65536
  - {name: angle_x, type: i32, scale: 1.0e-7, unit: rad}  # integrated rotation about FOG x
  - {name: angle_y, type: i32, scale: 1.0e-7, unit: rad}
  - {name: angle_z, type: i32, scale: 1.0e-7, unit: rad}
checksum:
  type: u8
  algorithm: sum8             # sum of the bytes after the sync bytes, mod 256
  covers: fields
length: 17                    # bytes, sync and checksum included
