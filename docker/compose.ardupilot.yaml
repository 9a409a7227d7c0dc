# ArduCopter SITL instead of the built-in autopilots, over docker/compose.yaml: one SITL
# container per UAV, built from YOUR ArduPilot source tree (with its submodules), physics
# through the world's JSON bridge, as `tetherlab run --autopilot ardupilot:PATH` does on one
# host (gcs/backends.py, Ardupilot: the same scenario changes, SITL arguments and ports).
#
#   ARDUPILOT_DIR=$HOME/ardupilot docker compose -f docker/compose.yaml \
#       -f docker/compose.ardupilot.yaml run --build --rm report
#   docker compose -f docker/compose.yaml -f docker/compose.ardupilot.yaml down
#
# SITL sends its JSON frames to an address (the world's, fixed on the network below) and
# serves MAVLink on tcp 5760 + 10 k (SERIAL0, the agent) and 5762 + 10 k (SERIAL1, the
# ground station's .tlog), k = I - 1: -I k keeps the world's JSON ports 9002 + 10 k apart.
networks:
  default:
    ipam:
      config:
        - subnet: 172.28.40.0/24

x-arducopter: &arducopter
  image: tetherlab-arducopter:latest
  build:
    context: ${ARDUPILOT_DIR:?set ARDUPILOT_DIR to an ArduPilot source tree}
    dockerfile_inline: |
      FROM python:3.11-slim
      RUN apt-get update && apt-get install -y --no-install-recommends g++ make git \
          && rm -rf /var/lib/apt/lists/* && pip install --no-cache-dir empy==3.3.4 pexpect future
      WORKDIR /ardupilot
      COPY . .
      RUN ./waf configure --board sitl && ./waf copter
  volumes:
    - runs:/runs
  depends_on:
    setup:
      condition: service_completed_successfully
    world:
      condition: service_started

services:
  setup:  # the ArduCopter defaults every SITL loads, as `tetherlab run` writes them
    image: ${TETHERLAB_IMAGE:-tetherlab:latest}
    volumes:
      - runs:/runs
    command: [ardupilot-params, configs/simulation.toml, --out, /runs/compose/ardupilot.parm]

  world:
    networks:
      default:
        ipv4_address: 172.28.40.10
    command: [world, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, world.physics_rate_hz=1600, --set, world.control_rate_hz=800, --set, 'initial.kind="ground"', --set, mission.track_at_s=75.0, --set, agent.arm_timeout_s=75.0, --set, agent.autopilot_lag_s=0.2, --set, 'ardupilot.json_bind="0.0.0.0"', --run, compose, --driver, 'ardupilot:all', --gate-agents, --record, /runs/compose, --duration, '245']

  gcs:
    command: [gcs, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, world.physics_rate_hz=1600, --set, world.control_rate_hz=800, --set, 'initial.kind="ground"', --set, mission.track_at_s=75.0, --set, agent.arm_timeout_s=75.0, --set, agent.autopilot_lag_s=0.2, --run, compose, --out, /runs/compose, --tlog-url, 'tcp:arducopter1:5762', --tlog-url, 'tcp:arducopter2:5772', --tlog-url, 'tcp:arducopter3:5782']

  arducopter1:
    <<: *arducopter
    command: [/ardupilot/build/sitl/bin/arducopter, --model, 'JSON:172.28.40.10', -I, '0', --sysid, '1', --home, '-35.363261,149.16523,582.0,0', --defaults, /runs/compose/ardupilot.parm, --wipe, --speedup, '100']

  arducopter2:
    <<: *arducopter
    command: [/ardupilot/build/sitl/bin/arducopter, --model, 'JSON:172.28.40.10', -I, '1', --sysid, '2', --home, '-35.363261,149.16523,582.0,0', --defaults, /runs/compose/ardupilot.parm, --wipe, --speedup, '100']

  arducopter3:
    <<: *arducopter
    command: [/ardupilot/build/sitl/bin/arducopter, --model, 'JSON:172.28.40.10', -I, '2', --sysid, '3', --home, '-35.363261,149.16523,582.0,0', --defaults, /runs/compose/ardupilot.parm, --wipe, --speedup, '100']

  agent1:
    depends_on:
      arducopter1:
        condition: service_started
    command: [agent, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, world.physics_rate_hz=1600, --set, world.control_rate_hz=800, --set, 'initial.kind="ground"', --set, mission.track_at_s=75.0, --set, agent.arm_timeout_s=75.0, --set, agent.autopilot_lag_s=0.2, --run, compose, --id, '1', --sim-time-waits, --params, /runs/compose/ardupilot.parm, --mavlink, 'tcp:arducopter1:5760']

  agent2:
    depends_on:
      arducopter2:
        condition: service_started
    command: [agent, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, world.physics_rate_hz=1600, --set, world.control_rate_hz=800, --set, 'initial.kind="ground"', --set, mission.track_at_s=75.0, --set, agent.arm_timeout_s=75.0, --set, agent.autopilot_lag_s=0.2, --run, compose, --id, '2', --sim-time-waits, --params, /runs/compose/ardupilot.parm, --mavlink, 'tcp:arducopter2:5770']

  agent3:
    depends_on:
      arducopter3:
        condition: service_started
    command: [agent, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, world.physics_rate_hz=1600, --set, world.control_rate_hz=800, --set, 'initial.kind="ground"', --set, mission.track_at_s=75.0, --set, agent.arm_timeout_s=75.0, --set, agent.autopilot_lag_s=0.2, --run, compose, --id, '3', --sim-time-waits, --params, /runs/compose/ardupilot.parm, --mavlink, 'tcp:arducopter3:5780']

