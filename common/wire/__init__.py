"""What crosses the network: message types and codec, transports (in-memory, Zenoh), fault injection, credentials."""
