#!/usr/bin/env python3
"""Tap a running fedaif team: subscribe to its block streams over iceoryx2 and decode blocks.

Usage: python3 scripts/tap.py --run RUN [--count N] [--timeout S]

Every party of a team publishes its blocks on a stream of its own: `fedaif/<RUN>/blocks/world`
and `fedaif/<RUN>/blocks/robot<i>`. The tap opens (never creates) each of them under the
fedaif iceoryx2 configuration (file prefix `fedaif_`), as one subscriber of the spare ones
the team leaves for taps, and prints one line per block received: kind name, sender, round,
count and the entries, decoded by `decode_block` of scripts/decode_block.py
(docs/wire-format.md, "Reading a live team"). It exits after N blocks, after S seconds, or
as soon as the team has ended (no stream has a publisher left), with status 0 if it decoded
at least one block and 1 otherwise (2 if the streams cannot be opened). Needs
`pip install iceoryx2==0.10.0`.
"""
import argparse
import ctypes
import os
import struct
import sys
import time

sys.dont_write_bytecode = True  # leave no __pycache__ in scripts/
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from decode_block import decode_block  # noqa: E402

import iceoryx2 as iox2  # noqa: E402

# BlockKind::name() of src/wire.rs.
KINDS = {
    1: "realized",
    2: "anticipated",
    3: "planned-visits",
    4: "planned-readings",
    5: "resource-change",
    6: "snapshot",
    7: "resource-realized",
    8: "request",
}
POLL = iox2.Duration.from_millis(5)  # between polls: a tap has no doorbell of its own
NOW = iox2.Duration.from_millis(0)


def fedaif_config():
    """The iceoryx2 configuration of src/runtime/iox2.rs: default root, prefix `fedaif_`."""
    cfg = iox2.config.default()
    cfg.global_cfg.prefix = iox2.FileName.new("fedaif_")
    return cfg


def open_blocks(node, run, party):
    """Open the block stream of `party` (`world`, `robot<i>`, `tap<k>`) as it is: Rust's
    `[u8]` slice (alignment 1).

    `Slice[ctypes.c_uint8]` is a dynamic payload with type name "u8", size 1 (a slice of
    `ctypes.c_char` or `c_byte` would be "c_char"/"i8" and fail with IncompatibleTypes);
    the user header is "()" as on the Rust side. Only `open()` is used and no limit is
    requested, so a tap can neither create the service nor change it.
    """
    name = iox2.ServiceName.new(f"fedaif/{run}/blocks/{party}")
    return (
        node.service_builder(name)
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .open()
    )


def publishers(service):
    """Publishers connected to the service now (one at most: the stream's owner)."""
    n = service.dynamic_config.number_of_publishers
    return n() if callable(n) else n


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="the team's run identifier")
    ap.add_argument("--count", type=int, default=0, help="stop after N blocks (0: no limit)")
    ap.add_argument("--timeout", type=float, default=10.0, help="stop after S seconds")
    args = ap.parse_args()

    node = (
        iox2.NodeBuilder.new()
        .config(fedaif_config())
        .name(iox2.NodeName.new(f"fedaif-pytap-{os.getpid()}-{args.run}"))
        .create(iox2.ServiceType.Ipc)
    )
    node.wait(NOW)  # installs iceoryx2's SIGINT/SIGTERM handler (until then SIGTERM kills)
    deadline = time.monotonic() + args.timeout
    # The first party of a team to start creates every stream, the observers' (`tap0` to
    # `tap3`) last: once `tap0` is there, the world's and every robot's are too.
    while True:
        try:
            open_blocks(node, args.run, "tap0")
            break
        except iox2.PublishSubscribeOpenError as e:
            # The team may still be starting: retry until the deadline.
            if time.monotonic() >= deadline:
                print(f"tap: cannot open fedaif/{args.run}/blocks/tap0: {e!r}", file=sys.stderr)
                return 2
            time.sleep(0.1)
    services = [("world", open_blocks(node, args.run, "world"))]
    while True:
        party = f"robot{len(services) - 1}"
        try:
            services.append((party, open_blocks(node, args.run, party)))
        except iox2.PublishSubscribeOpenError:
            break  # past the last robot of the team
    subscribers = []
    try:
        for party, service in services:
            # One of the spare subscribers the team leaves for taps (buffer: the
            # service's 64 samples).
            subscribers.append(service.subscriber_builder().create())
    except iox2.SubscriberCreateError as e:
        print(f"tap: no subscriber slot on fedaif/{args.run}/blocks/{party}: {e!r}", file=sys.stderr)
        for sub in subscribers:
            sub.delete()
        return 2
    print(f"tap: reading {len(services)} streams (the world and {len(services) - 1} robots)", file=sys.stderr)

    decoded = bad = 0
    seen_publishers = False
    next_stream = 0
    try:
        while time.monotonic() < deadline and not (args.count and decoded >= args.count):
            sample = None
            for k in range(len(subscribers)):  # round robin: no stream starves the others
                j = (next_stream + k) % len(subscribers)
                sample = subscribers[j].receive()
                if sample is not None:
                    next_stream = j + 1
                    break
            if sample is None:
                live = sum(publishers(service) for _, service in services)
                if live > 0:
                    seen_publishers = True
                elif seen_publishers:  # not before the team's first publisher is up
                    print("tap: the team has ended (no publisher left)", file=sys.stderr)
                    break
                node.wait(POLL)  # raises NodeWaitFailure on SIGINT/SIGTERM
                continue
            buf = bytes(sample.payload().as_memory_view())
            # Return the sample at once: the service lets a subscriber borrow only 2, and
            # with safe overflow off a full tap buffer makes the team's publishers wait.
            sample.delete()
            try:
                head, entries = decode_block(buf)
            except (ValueError, struct.error) as e:
                bad += 1
                print(f"tap: undecodable block ({len(buf)} bytes): {e}", file=sys.stderr)
                continue
            decoded += 1
            if decoded % 64 == 0:
                node.wait(NOW)  # a busy stream must not hide a termination request
            kind = KINDS.get(head["kind"], f"unknown-kind-{head['kind']}")
            body = " ".join(f"{i}:{v!r}" for i, v in entries)
            print(
                f"{kind} sender={head['sender']} round={head['round']} "
                f"count={head['count']} entries=[{body}]",
                flush=True,
            )
    except iox2.NodeWaitFailure:
        print("tap: interrupted", file=sys.stderr)
    finally:
        for sub in subscribers:
            sub.delete()  # leave the team's subscriber slots free again
    print(f"tap: decoded {decoded} blocks, {bad} undecodable", file=sys.stderr)
    return 0 if decoded > 0 else 1


if __name__ == "__main__":
    sys.exit(main())
