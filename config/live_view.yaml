# live_view: the live graph in Foxglove / Lichtblick (Foxglove WebSocket protocol, foxglove-sdk).
# Open ws://<host>:8765 in the app, then the layout config/foxglove/his_control_layout.json.
# Topics are subscribed only while a client shows them; bytes are forwarded as on the wire.
live_view:
  ros__parameters:
    # what the shipped layout shows (relative names resolve in the node's namespace)
    topics: >-
      roll/measured, roll/estimate, actuator/state, actuator/speed_cmd,
      his/pressure/p1, his/pressure/p2, disturbance/roll_moment, disturbance/measured,
      sim/truth, fvi/progress, /diagnostics
    topic_regex: ''
    exclude_regex: ''
    max_rate_hz: 0.0                  # per topic; 0: every message
    # a slow link: the 200 Hz streams at 50 Hz are still smooth plots
    rate_limits: 'sim/truth:50, lvdt/left/raw:50, lvdt/right/raw:50'
    host: 127.0.0.1                   # 0.0.0.0 serves every interface: trusted networks only
    port: 8765
    allow_client_publish: false       # clients may not publish on ROS topics
    client_publish_topics: ''         # with allow_client_publish: the only topics allowed
    allow_parameters: false           # clients may not read or set parameters
    best_effort: true                 # no acknowledgements: the publishers' least work
    poll_rate_hz: 50.0                # queues taken 50 times a second: the view lags <= 20 ms
    qos_depth: 50                     # holds a poll period of a 1 kHz topic
    nice: 10                          # the view yields the CPU to the loop
