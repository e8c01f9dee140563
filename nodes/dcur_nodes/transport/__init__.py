"""How the nodes talk: service clients, the player feed, flow control, stream integrity, the wait set."""
