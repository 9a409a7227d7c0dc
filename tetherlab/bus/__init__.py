"""The contract between processes: Zenoh keys, typed messages with a compact binary encoding,
and session configuration. Decoding happens at the boundary; a bad message raises
DecodeError and is dropped and counted by the receiver."""
