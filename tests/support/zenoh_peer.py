"""A plain Zenoh peer (PyPI eclipse-zenoh, no auvmpc code) that attacks a loop's link, for
tests/link_auth.rs: what the outside tester of issue 25 did.

It connects to the link's endpoint from a source address of its own (`--bind`, so that the
loop's log can be checked for it), with the key of `--key` or none, finds the loop's services
the way any peer can (the carrier's offers: liveliness tokens `iox2/v1/offer/<hash>/<fp>/<peer>`,
each answering a query with its service descriptor, in which the type names are plain text),
and puts forged frames (user header, then payload: the carrier's frame) on their channels
`iox2/v1/channel/<hash>/<fp>`, over and over until it is killed:

- `--forge stop`: the Supervisor's STOP;
- `--forge switch`: a switch to controller 9 (which does not exist) and commands from
  controller 9 with tau = (123, -77, 11) for the ticks it sees in the estimates, then a STOP.

The layouts are those the README documents (Sample layouts). It appends what it did to
`--report`, one line each the first time: `opened as uid N`, `found <type> at <key>`, `sent <what>`.
"""

import argparse
import json
import os
import struct
import sys
import time

import zenoh

LAYOUT_VERSION = 5
RUN, STOP = 1, 2
FORGED_ID = 9
FORGED_TAU = (123.0, -77.0, 11.0)


def supervisor(mode, active_id, generation):
    # layout_version, mode, active_id, generation, ticks, effective_tick, reason (manual),
    # registry (0: "everyone's samples count"), then the registry's pids and ids, all 0
    head = struct.pack("<IIIIQQII", LAYOUT_VERSION, mode, active_id, generation, 1_000_000, 0, 0, 0)
    return head + bytes(4 * 4 + 2 * 12 * 4)


def command(tick):
    header = struct.pack("<II", FORGED_ID, 1)  # controller_id, generation
    payload = struct.pack(
        "<IIQ3d3dQQII", LAYOUT_VERSION, 0, tick, *FORGED_TAU, 0.0, 0.0, 0.0, 0, 0, 1, 254
    )
    return header + payload


class Report:
    def __init__(self, path):
        self.path, self.said = path, set()

    def once(self, line):
        if line not in self.said:
            self.said.add(line)
            with open(self.path, "a") as f:
                f.write(line + "\n")


def channels(session, wanted):
    """The channel of each wanted type name (publish-subscribe: its descriptor names the type)."""
    found = {}
    for reply in session.liveliness().get("iox2/v1/offer/**", timeout=1.0):
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        parts = key.split("/")
        if len(parts) != 6:
            continue
        for described in session.get(key, timeout=1.0):
            if described.ok is None:
                continue
            descriptor = described.ok.payload.to_bytes()
            for name in wanted:
                if name.encode() in descriptor:
                    found[name] = f"iox2/v1/channel/{parts[3]}/{parts[4]}"
    return found


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--bind", required=True, help="HOST:PORT this peer connects from")
    parser.add_argument("--key", help="a link.key (ROLE:SECRET) to authenticate with")
    parser.add_argument("--forge", choices=["stop", "switch"], required=True)
    parser.add_argument("--report", required=True)
    args = parser.parse_args()
    report = Report(args.report)

    config = zenoh.Config()
    settings = {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": [],
        "connect/endpoints": [f"{args.connect}#bind={args.bind}"],
    }
    if args.key:
        user, password = open(args.key).read().strip().split(":", 1)
        settings["transport/auth/usrpwd/user"] = user
        settings["transport/auth/usrpwd/password"] = password
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    session = zenoh.open(config)
    report.once(f"opened as uid {os.getuid()}")

    wanted = ["auvmpc::Supervisor", "auvmpc::CommandHeader", "auvmpc::Estimate"]
    ticks = []
    estimates = None
    generation = 1000
    while True:
        found = channels(session, wanted)
        for name, key in sorted(found.items()):
            report.once(f"found {name} at {key}")
        if estimates is None and "auvmpc::Estimate" in found:
            # The estimates' tick (offset 8) is what a command answers.
            def on_estimate(sample):
                data = sample.payload.to_bytes()
                if len(data) >= 16:
                    ticks.append(struct.unpack_from("<Q", data, 8)[0])

            estimates = session.declare_subscriber(found["auvmpc::Estimate"], on_estimate)
        orders = found.get("auvmpc::Supervisor")
        if orders is not None:
            generation += 2
            if args.forge == "switch":
                session.put(orders, supervisor(RUN, FORGED_ID, generation))
                report.once(f"sent a switch to controller {FORGED_ID}")
                commands = found.get("auvmpc::CommandHeader")
                if commands is not None:
                    for tick in sorted(set(ticks[-5:] + [0, 1, 2])):
                        session.put(commands, command(tick))
                    report.once(f"sent commands as controller {FORGED_ID}")
            session.put(orders, supervisor(STOP, 1, generation + 1))
            report.once("sent a STOP")
        time.sleep(0.05)


if __name__ == "__main__":
    sys.exit(main())
