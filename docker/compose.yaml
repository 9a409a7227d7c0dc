# The paper's 3-UAV simulation rehearsed by containers, every role its own service, as the
# roles would be spread over a lab's machines: a Zenoh router (zenohd), the world (physics,
# sensors and the three built-in autopilots, each its own MAVLink endpoint), the ground
# station, one agent per UAV (one definition, x-agent), and the report once the ground
# station is done. Nothing is shared but the scenario file (in the image) and the bus; the
# run directory is the volume `runs` (runs/compose/report.md).
#
#   docker compose -f docker/compose.yaml run --build --rm report   # the rehearsal, its report
#   docker compose -f docker/compose.yaml down                       # the router, the world
#
# The same commands run as processes on one host or several (tests/test_deploy.py runs them
# so); on separate hosts replace the service names by the hosts' addresses.
name: tetherlab

x-tetherlab: &tetherlab
  image: ${TETHERLAB_IMAGE:-tetherlab:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  volumes:
    - runs:/runs

x-agent: &agent
  <<: *tetherlab
  depends_on:
    world:
      condition: service_started
    gcs:
      condition: service_started

services:
  zenohd:
    # Zenoh's own router, of the version the Python sessions are (pyproject: eclipse-zenoh 1.x)
    image: ${ZENOH_IMAGE:-eclipse/zenoh:1.10.2}
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]

  world:
    <<: *tetherlab
    depends_on: [zenohd]
    command:
      - world
      - configs/simulation.toml
      - --set
      - bus.router="tcp/zenohd:7447"
      - --set
      - autopilot.bind="0.0.0.0"   # the agents' MAVLink comes from other containers
      - --run
      - compose
      - --driver
      - hosted:all
      - --gate-agents
      - --record
      - /runs/compose
      - --duration
      - "170"                      # the mission's 80 s, landing allowance and margin

  gcs:
    <<: *tetherlab
    depends_on: [zenohd]
    command:
      - gcs
      - configs/simulation.toml
      - --set
      - bus.router="tcp/zenohd:7447"
      - --set
      - agent.mavlink_url="tcp:world:{port}"   # the .tlog recorders, as the agents
      - --run
      - compose
      - --out
      - /runs/compose

  agent1:
    <<: *agent
    command: [agent, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, 'agent.mavlink_url="tcp:world:{port}"', --run, compose, --id, "1"]
  agent2:
    <<: *agent
    command: [agent, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, 'agent.mavlink_url="tcp:world:{port}"', --run, compose, --id, "2"]
  agent3:
    <<: *agent
    command: [agent, configs/simulation.toml, --set, 'bus.router="tcp/zenohd:7447"', --set, 'agent.mavlink_url="tcp:world:{port}"', --run, compose, --id, "3"]

  report:  # once the ground station and every agent are done (the world runs on to its end)
    <<: *tetherlab
    depends_on:
      world:
        condition: service_started
      gcs:
        condition: service_completed_successfully
      agent1:
        condition: service_completed_successfully
      agent2:
        condition: service_completed_successfully
      agent3:
        condition: service_completed_successfully
    command: [report, /runs/compose]

volumes:
  runs:
