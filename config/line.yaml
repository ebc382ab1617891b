# cablecell — the line interface (Modbus TCP server in the cell).
line:
  host: 127.0.0.1
  port: 5020                  # 502 needs root on most systems; set 502 on the cell
  device_id: 1
  heartbeat_timeout_s: 1.0    # line_heartbeat unchanged this long → an executing cell goes to Held
  cell_heartbeat_s: 0.05      # cell_heartbeat increments at this period
