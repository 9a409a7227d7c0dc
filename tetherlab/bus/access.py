"""The secured bus's access policy: who may publish and read what, by role (docs/bus.md).

Every process of a secured run holds a certificate whose common name is its role
(bus/certs.py), and every Zenoh session of the run applies this same policy to what crosses
its links, so a rule holds whichever peer a sample passes through. Nothing is allowed that
a rule does not allow (a certificate of the run's CA naming no role of this run reaches
nothing), and:

- a stream is published only by its owner: world/** by the world, gcs/** by the ground
  station, agent/I/** by agent I, autopilot/I/** by autopilot I (a forged actuator command
  or agent "done" from any other role is refused where it arrives), and agent I's presence
  (its liveliness token) is agent I's alone;
- an agent or an autopilot receives only its own UAV's streams (world/I/**, and for the
  autopilot agent I's), the ground station's (the mission) and the world's last word: never
  the payload's truth or its UWB fix (world/0/truth, world/0/uwb: for validation), the
  world's events and status, or another UAV's streams, and it may not subscribe to them;
- the world hears the agents, the autopilots and the ground station; the ground station and
  an observer (a tool that only watches) hear everything, and an observer publishes nothing.

Pure data: a dict in Zenoh's `access_control` configuration format.
"""

from __future__ import annotations

from .keys import PREFIX


def roles_for(n_uavs: int) -> list[str]:
    """Every role of a run of N UAVs, each a certificate's common name: the world (with the
    autopilots it hosts), the ground station, an observer, an agent and an autopilot (a
    `tetherlab autopilot` process) per UAV."""
    return (
        ["world", "gcs", "observer"]
        + [f"agent{i}" for i in range(1, n_uavs + 1)]
        + [f"autopilot{i}" for i in range(1, n_uavs + 1)]
    )


ROUTER = "router"  # the common name of a run's router's certificate ([bus] router)

# the messages of Zenoh's access control (zenoh's DEFAULT_CONFIG.json5) this run uses:
# samples, and the declarations that make them flow (a subscription, a watch on presence)
DATA = ["put", "delete"]
DECLARE = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
TOKEN = ["liveliness_token"]


def _kind(role: str) -> tuple[str, int | None]:
    """("agent", 2) for agent2; (role, None) for a role of no UAV."""
    for kind in ("agent", "autopilot"):
        if role.startswith(kind) and role[len(kind) :].isdigit():
            return kind, int(role[len(kind) :])
    return role, None


def _owns(role: str) -> list[str]:
    """What a role publishes (key expressions under tetherlab/<run>/): its own subtree."""
    kind, uav = _kind(role)
    if kind == "observer":
        return []
    return [f"{kind}/**"] if uav is None else [f"{kind}/{uav}/**"]


def _reads(role: str) -> list[str]:
    """What a role may receive from the others."""
    kind, uav = _kind(role)
    if kind in ("gcs", "observer"):
        return ["**"]
    if kind == "world":  # the source of every truth: it hears every other role
        return ["agent/*/**", "autopilot/*/**", "gcs/**"]
    own = [f"world/{uav}/**", "world/0/ended", "gcs/**"]  # gcs/**: the mission, the run's end
    return [*own, f"agent/{uav}/**"] if kind == "autopilot" else own


def _watches(role: str) -> list[str]:
    """Whose presence (agent I's liveliness token, at agent/I/state) a role may watch."""
    kind, uav = _kind(role)
    if kind == "autopilot":
        return [f"agent/{uav}/state"]
    return [] if kind == "agent" else ["agent/*/state"]


def _unreadable(role: str, n_uavs: int) -> list[str]:
    """What an agent or an autopilot may not even subscribe to (a subscription to all of a
    run, tetherlab/<run>/**, is taken, and only what it may read flows to it)."""
    kind, uav = _kind(role)
    if kind not in ("agent", "autopilot"):
        return []
    keys = [f"world/0/{s}" for s in ("truth", "uwb", "events", "status", "clock")]
    keys += [
        f"{k}/{j}/**"
        for j in range(1, n_uavs + 1)
        if j != uav
        for k in ("world", "agent", "autopilot")
    ]
    if kind == "agent":  # it talks MAVLink to its autopilot, not the bus
        keys.append(f"autopilot/{uav}/**")
    return keys


def access_policy(n_uavs: int, via_router: str | None = None) -> dict:
    """Zenoh's `access_control` for every session of a run of N UAVs: deny unless a rule
    allows. Zenoh applies a rule to the remote end of each link (its certificate's common
    name) in both flows: a session takes in (ingress) a sample only from its owner and
    sends one out (egress) only to a role that may read it, so a certificate of the run's
    CA that names no role of this run (another name, or an agent of a UAV the run does not
    fly) is sent nothing and heard in nothing.

    `via_router`: this session's role when it is a client of the run's router (common name
    `router`), which relays every role's samples: this session takes from the router what
    its own role may read and gives it what its role owns; the router's own policy (this
    one without `via_router`) tells the roles apart.
    """
    roles = roles_for(n_uavs)
    rules: list[dict] = []
    policies: list[dict] = []

    def rule(name, subjects, messages, flows, keys, permission="allow"):
        if keys:
            keys = [f"{PREFIX}/*/{k}" for k in keys]
            rules.append(
                {
                    "id": name,
                    "messages": messages,
                    "flows": flows,
                    "permission": permission,
                    "key_exprs": keys,
                }
            )
            policies.append({"rules": [name], "subjects": subjects})

    for role in roles:
        kind, uav = _kind(role)
        # what it sends is taken in from it only: a forged actuator command, agent "done"
        # or world's last word from any other role is refused where it arrives
        rule(f"from_{role}", [role], DATA, ["ingress"], _owns(role))
        if kind == "agent":  # no one else may say that agent I is alive
            rule(f"presence_of_{role}", [role], TOKEN, ["ingress"], [f"agent/{uav}/state"])
        # what it may read is sent out to it
        rule(f"to_{role}", [role], DATA, ["egress"], _reads(role))
        rule(f"presence_to_{role}", [role], TOKEN, ["egress"], _watches(role))
        # its subscriptions and watches are taken on any key of the run (the rules above
        # decide what then flows to it), but for what an agent or autopilot may never read
        rule(f"subscriptions_of_{role}", [role], DECLARE, ["ingress"], ["**"])
        rule(
            f"forbidden_to_{role}", [role], DECLARE, ["ingress"], _unreadable(role, n_uavs), "deny"
        )
    # a session tells every role what it subscribes to: that says only what it wants to
    # hear (a stranger is not told even that)
    rule("subscriptions_to_roles", list(roles), DECLARE, ["egress"], ["**"])
    subjects = [{"id": r, "cert_common_names": [r]} for r in roles]
    if via_router is not None:
        subjects.append({"id": ROUTER, "cert_common_names": [ROUTER]})
        kind, uav = _kind(via_router)
        rule("router_delivers", [ROUTER], DATA, ["ingress"], _reads(via_router))
        rule("router_takes", [ROUTER], DATA, ["egress"], _owns(via_router))
        rule("router_presence_in", [ROUTER], TOKEN, ["ingress"], _watches(via_router))
        if kind == "agent":
            rule("router_presence_out", [ROUTER], TOKEN, ["egress"], [f"agent/{uav}/state"])
        rule("router_declarations", [ROUTER], DECLARE, ["ingress", "egress"], ["**"])
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
