"""The secured bus's access policy: who may publish and read what, by role (docs/bus.md).

Every process of a secured run holds a certificate whose common name is its role
(bus/certs.py), and every Zenoh session of the run applies this same policy to what crosses
its links, so a rule holds whichever peer a sample passes through:

- a stream is published only by its owner: world/** by the world, gcs/** by the ground
  station, agent/I/** by agent I, autopilot/I/** by autopilot I (a forged actuator command
  or agent "done" from any other role is refused where it arrives);
- an agent or an autopilot receives only its own UAV's streams (world/I/**, agent I's state,
  the autopilot's own commands), the mission and the world's last word: never the payload's
  truth or its UWB fix (world/0/truth, world/0/uwb: for validation), the world's events and
  status, or another UAV's streams, and it may not subscribe to them;
- an observer (a tool that only watches) publishes nothing and reads what the ground
  station reads.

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


def access_policy(n_uavs: int) -> dict:
    roles = roles_for(n_uavs)
    owners = {"world": "world/**", "gcs": "gcs/**"}
    for i in range(1, n_uavs + 1):
        owners[f"agent{i}"] = f"agent/{i}/**"
        owners[f"autopilot{i}"] = f"autopilot/{i}/**"
    rules, subjects, policies = [], [], []
    for role in roles:
        subjects.append({"id": role, "cert_common_names": [role]})
    for owner, keys in owners.items():
        rule = f"only_{owner}_publishes"
        rules.append(
            {
                "id": rule,
                # a presence token too: no one else may say that an agent is alive
                "messages": ["put", "delete", "liveliness_token"],
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": [f"{PREFIX}/*/{keys}"],
            }
        )
        policies.append({"rules": [rule], "subjects": [r for r in roles if r != owner]})
    ground = [f"{PREFIX}/*/world/0/{s}" for s in ("truth", "uwb", "events", "status")]
    for i in range(1, n_uavs + 1):
        others = [j for j in range(1, n_uavs + 1) if j != i]
        for role in (f"agent{i}", f"autopilot{i}"):
            keys = ground + [
                f"{PREFIX}/*/{kind}/{j}/**"
                for j in others
                for kind in ("world", "agent", "autopilot")
            ]
            if role.startswith("agent"):  # it talks MAVLink to its autopilot, not the bus
                keys.append(f"{PREFIX}/*/autopilot/{i}/**")
            rule = f"{role}_reads_its_own"
            rules.append(
                {
                    "id": rule,
                    "messages": ["put", "delete", "declare_subscriber", "query"],
                    "flows": ["ingress", "egress"],
                    "permission": "deny",
                    "key_exprs": keys,
                }
            )
            policies.append({"rules": [rule], "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
