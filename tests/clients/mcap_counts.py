"""Reads an ADIS flight log with the reference MCAP reader (PyPI `mcap`) and prints, as JSON,
what it holds: per topic the message count, schema name and encodings, whether every message
is JSON and whether log times never go back; and the metadata records.

Usage: mcap_counts.py LOG.mcap
"""
import json
import sys

from mcap.reader import make_reader


def main(path):
    topics = {}
    last = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            t = topics.setdefault(
                channel.topic,
                {
                    "count": 0,
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                    "all_json": True,
                    "time_increasing": True,
                },
            )
            t["count"] += 1
            try:
                json.loads(message.data)
            except ValueError:
                t["all_json"] = False
            if channel.topic in last and message.log_time < last[channel.topic]:
                t["time_increasing"] = False
            last[channel.topic] = message.log_time
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    stats = summary.statistics if summary else None
    print(
        json.dumps(
            {
                "topics": topics,
                "metadata": metadata,
                "statistics_message_count": stats.message_count if stats else None,
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
