# The one declaration of what runs, with which command and environment.
#   Simulation (default):  docker compose up         — or, without Docker: padland up
#   Flight (real camera and PX4): docker compose --profile flight up camera detector tracker controller gateway router
#     with PADLAND_CLOCK=wall and the gateway's MAVLink connection set for the autopilot link.
# `padland up` reads this file and runs the same services as local processes (tests check they agree).
# Every service is one process of the same image; all of them meet at the router on 7447.
# Defaults live in each service's settings; only deployment choices are set here.
# restart: the services that resume on their own (router, detector, tracker, controller from
#   the bus; the gateway from the autopilot: armed in the air, it takes the vehicle back into
#   OFFBOARD from whatever PX4's offboard-loss failsafe chose) restart on failure; `padland up`
#   applies the same policies (with back-off, a budget, and a hang check) and lists every restart
#   in its summary. The sim does not: it is the world.

x-padland: &padland
  image: padland:latest
  build: .
  network_mode: host        # loopback Zenoh endpoint and MAVLink UDP, as on the drone itself
  restart: "no"             # the default; services that resume from the bus say on-failure

x-env: &env
  PADLAND_VEHICLE: ${PADLAND_VEHICLE:-uav1}
  PADLAND_ZENOH_CONNECT: ${PADLAND_ZENOH_CONNECT:-tcp/127.0.0.1:7447}
  PADLAND_CLOCK: ${PADLAND_CLOCK:-sim}

services:
  router:
    <<: *padland
    restart: on-failure
    command: ["padland", "run", "router"]
    environment:
      <<: *env
      PADLAND_ROUTER_LISTEN: ${PADLAND_ROUTER_LISTEN:-tcp/127.0.0.1:7447}

  detector:
    <<: *padland
    restart: on-failure
    command: ["padland", "run", "detector"]
    environment:
      <<: *env
      # glibc keeps a malloc arena per thread (the search worker, Zenoh's). Two arenas: peak
      # RSS 134-137 MB instead of 144 MB in a real-time landing, at the same latency (bench: 137-142
      # against 142-147 MB).
      MALLOC_ARENA_MAX: ${MALLOC_ARENA_MAX:-2}
    depends_on: [router]

  tracker:
    <<: *padland
    restart: on-failure
    command: ["padland", "run", "tracker"]
    environment:
      <<: *env
    depends_on: [router]

  controller:
    <<: *padland
    restart: on-failure
    command: ["padland", "run", "controller"]
    environment:
      <<: *env
    depends_on: [router]

  gateway:
    <<: *padland
    command: ["padland", "run", "gateway"]
    environment:
      <<: *env
      PADLAND_GATEWAY_MAVLINK_CONNECTION: ${PADLAND_GATEWAY_MAVLINK_CONNECTION:-udpin:0.0.0.0:14540}
    depends_on: [router]
    restart: on-failure

  sim:
    <<: *padland
    command: ["padland", "run", "sim"]
    environment:
      <<: *env
      PADLAND_SIM_MAVLINK_CONNECTION: ${PADLAND_SIM_MAVLINK_CONNECTION:-udpout:127.0.0.1:14540}
    depends_on: [router, detector, tracker, controller, gateway]

  camera:
    <<: *padland
    profiles: ["flight"]      # the sim publishes frames in its place in simulation
    command: ["padland", "run", "camera"]
    environment:
      <<: *env
      PADLAND_CLOCK: wall
      PADLAND_CAMERA_SOURCE: ${PADLAND_CAMERA_SOURCE:-0}
    devices: ["/dev/video0:/dev/video0"]
    depends_on: [router]
