"""Reads an MCAP file written by `cmufc review --mcap` with the `mcap` package from PyPI
(not our writer's crate) and the run's tlogs with pymavlink, and prints one JSON object:

- "channels": per topic, the schema name and encoding, the message encoding, the number of
  messages read, and whether every message parsed as JSON;
- "fix": per vehicle topic, the first latitude and longitude;
- "scene", "last_scene": the entity ids of the first and of the last SceneUpdate and their numbers
  of spheres and link lines;
- "events": the messages of the /events topic.

Usage: mcap_read.py FILE.mcap
"""

import json
import sys

from mavcheck import emit
from mcap.reader import make_reader


def read_mcap(path):
    channels, fix, scene, last_scene, events = {}, {}, None, None, []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for c in summary.channels.values():
            s = summary.schemas[c.schema_id]
            channels[c.topic] = {
                "schema": s.name,
                "schema_encoding": s.encoding,
                "message_encoding": c.message_encoding,
                "schema_title": json.loads(s.data).get("title"),
                "read": 0,
                "json": True,
            }
        for schema, channel, message in reader.iter_messages():
            ch = channels[channel.topic]
            ch["read"] += 1
            try:
                d = json.loads(message.data)
            except ValueError:
                ch["json"] = False
                continue
            if schema.name == "foxglove.LocationFix" and channel.topic not in fix:
                fix[channel.topic] = [d["latitude"], d["longitude"]]
            if schema.name == "foxglove.SceneUpdate":
                ents = {e["id"]: e for e in d["entities"]}
                last_scene = {
                    "ids": sorted(ents),
                    "spheres": len(ents["vehicles"]["spheres"]),
                    "links": len(ents["links"]["lines"]),
                }
                if scene is None:
                    scene = last_scene
            if schema.name == "foxglove.Log":
                events.append(d["message"])
    return channels, fix, scene, last_scene, events


def main():
    channels, fix, scene, last_scene, events = read_mcap(sys.argv[1])
    emit({"channels": channels, "fix": fix, "scene": scene, "last_scene": last_scene, "events": events})


if __name__ == "__main__":
    main()
