"""Read a shakerd MCAP file with Python's `mcap` package and print what it holds as JSON.

Usage: check_mcap.py FILE        (a finished file: indexed reader, summary checked)
       check_mcap.py --cut FILE  (a cut file: NonSeekingReader, every complete chunk)

Decodes every JSON channel with json.loads and every /samples message by hand from the
protobuf wire format (and checks the schema's FileDescriptorSet with google.protobuf when
it is installed).
"""
import json
import struct
import sys

from mcap.reader import NonSeekingReader, make_reader


def varint(buf, i):
    v = shift = 0
    while True:
        b = buf[i]
        i += 1
        v |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return v, i


def decode_samples(buf):
    out = {"accel": [], "ref": []}
    i = 0
    while i < len(buf):
        key, i = varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            v, i = varint(buf, i)
            out[{1: "first_index", 3: "host_time_ns", 4: "lost_before"}[field]] = v
        elif wire == 1:
            out["dt_s"] = struct.unpack_from("<d", buf, i)[0]
            i += 8
        elif wire == 2:
            n, i = varint(buf, i)
            vals = list(struct.unpack_from("<%df" % (n // 4), buf, i))
            out["accel" if field == 5 else "ref"] = vals
            i += n
        else:
            raise ValueError("unexpected wire type %d" % wire)
    return out


def check_descriptor(data):
    try:
        from google.protobuf import descriptor_pb2
    except ImportError:
        return None
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    msg = fds.file[0].message_type[0]
    return [f.name for f in msg.field]


def main():
    cut = sys.argv[1] == "--cut"
    path = sys.argv[-1]
    counts, frames, descriptor = {}, 0, None
    # Every JSON message is validated against its channel's JSON schema (python-jsonschema).
    validators, validated = {}, 0
    result_error = None
    with open(path, "rb") as f:
        reader = NonSeekingReader(f) if cut else make_reader(f)
        stats = None
        if not cut:
            stats = reader.get_summary().statistics
        next_index = None
        messages = reader.iter_messages(log_time_order=not cut)
        while True:
            try:
                schema, channel, message = next(messages)
            except StopIteration:
                break
            except Exception as e:  # the open chunk of a cut file
                if not cut:
                    raise
                result_error = repr(e)
                break
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "json":
                obj = json.loads(message.data)
                if schema is not None and schema.encoding == "jsonschema":
                    validator = validators.get(schema.id)
                    if validator is None:
                        import jsonschema
                        spec = json.loads(schema.data)
                        jsonschema.Draft202012Validator.check_schema(spec)
                        validator = jsonschema.Draft202012Validator(spec)
                        validators[schema.id] = validator
                    validator.validate(obj)
                    validated += 1
            elif channel.topic == "/samples":
                if descriptor is None:
                    descriptor = check_descriptor(schema.data) or []
                s = decode_samples(message.data)
                assert len(s["accel"]) == len(s["ref"]) > 0
                if next_index is not None:
                    assert s.get("first_index", 0) == next_index, "gap in /samples"
                next_index = s.get("first_index", 0) + len(s["accel"])
                frames += len(s["accel"])
        result = {
            "counts": counts,
            "frames": frames,
            "descriptor_fields": descriptor,
            "schema_validated": validated,
        }
        if cut:
            result["stopped_by"] = result_error
        if stats is not None:
            by_id = {}
            summary = reader.get_summary()
            for cid, n in stats.channel_message_counts.items():
                by_id[summary.channels[cid].topic] = n
            result["summary_counts"] = by_id
            result["message_count"] = stats.message_count
            result["metadata"] = [m.name for m in reader.iter_metadata()]
            result["attachments"] = [a.name for a in reader.iter_attachments()]
        if not cut:
            result["protobuf_decoder"] = check_with_protobuf_decoder(path)
    print(json.dumps(result))


def check_with_protobuf_decoder(path):
    """Decode /samples with mcap-protobuf-support (what Foxglove-like tools do: only the
    schema in the file), if installed; compare with the hand decoder."""
    try:
        from mcap_protobuf.decoder import DecoderFactory
    except ImportError:
        return None
    n = 0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, message, decoded in reader.iter_decoded_messages(topics=["/samples"]):
            mine = decode_samples(message.data)
            assert decoded.first_index == mine.get("first_index", 0)
            assert list(decoded.accel) == mine["accel"]
            assert list(getattr(decoded, "ref")) == mine["ref"]
            n += 1
    return n


if __name__ == "__main__":
    main()
