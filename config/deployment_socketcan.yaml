# The default 30 m surface (162 masters) on real hardware: six SocketCAN buses (CAN FD adapters,
# can0..can5, 1 Mbit/s nominal, 2 Mbit/s data), 27 masters each, in three sector processes on
# three hosts. `hexapod-ros surface run --deployment config/deployment_socketcan.yaml` (all on one
# machine), or `hexapod-ros surface host --deployment FILE --host NAME` on each host.
# The system sets the bit rates: `ip link set can0 type can bitrate 1000000 dbitrate 2000000 fd on`.
# 27 hexapods at 10 Hz plan 51.4 % of a classic bus (over the 50 % rule); with the six targets of a
# hexapod in one CAN FD frame (fd_targets) they plan 35 %.
deployment:
  control_rate: 10.0          # [Hz] leg commands while moving; the controllers' status rate
  max_bus_load: 0.5           # planned worst case per bus (every master streaming at once)
  namespace: /surface
  driver_config: ''           # '' = the packaged config/driver.yaml (timeouts, speed limit)
  # SCHED_FIFO priorities (0: normal scheduling). The sectors command the steppers: 50, as
  # ros2_control's controller manager; the recorder below them. A user needs an rtprio limit
  # (/etc/security/limits.conf: `@realtime - rtprio 99`), else each process warns and runs normally.
  realtime: {sector: 50, simulator: 0, recorder: 40}
  sectors:
  - {name: sector0, host: sector-a}
  - {name: sector1, host: sector-b}
  - {name: sector2, host: sector-c}
  hosts:
  - {name: sector-a, address: 10.77.0.2}
  - {name: sector-b, address: 10.77.0.3}
  - {name: sector-c, address: 10.77.0.4}
  buses:
  - name: can0
    sector: sector0
    fd_targets: true
    transport: {interface: socketcan, channel: can0, bitrate: 1000000, data_bitrate: 2000000}
    masters: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26]
  - name: can1
    sector: sector0
    fd_targets: true
    transport: {interface: socketcan, channel: can1, bitrate: 1000000, data_bitrate: 2000000}
    masters: [27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51,
              52, 53]
  - name: can2
    sector: sector1
    fd_targets: true
    transport: {interface: socketcan, channel: can2, bitrate: 1000000, data_bitrate: 2000000}
    masters: [54, 55, 56, 57, 58, 59, 60, 61, 62, 63, 64, 65, 66, 67, 68, 69, 70, 71, 72, 73, 74, 75, 76, 77, 78,
              79, 80]
  - name: can3
    sector: sector1
    fd_targets: true
    transport: {interface: socketcan, channel: can3, bitrate: 1000000, data_bitrate: 2000000}
    masters: [81, 82, 83, 84, 85, 86, 87, 88, 89, 90, 91, 92, 93, 94, 95, 96, 97, 98, 99, 100, 101, 102, 103, 104,
              105, 106, 107]
  - name: can4
    sector: sector2
    fd_targets: true
    transport: {interface: socketcan, channel: can4, bitrate: 1000000, data_bitrate: 2000000}
    masters: [108, 109, 110, 111, 112, 113, 114, 115, 116, 117, 118, 119, 120, 121, 122, 123, 124, 125, 126, 127,
              128, 129, 130, 131, 132, 133, 134]
  - name: can5
    sector: sector2
    fd_targets: true
    transport: {interface: socketcan, channel: can5, bitrate: 1000000, data_bitrate: 2000000}
    masters: [135, 136, 137, 138, 139, 140, 141, 142, 143, 144, 145, 146, 147, 148, 149, 150, 151, 152, 153, 154,
              155, 156, 157, 158, 159, 160, 161]
  simulators: []              # real controllers: no simulator
