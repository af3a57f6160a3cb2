"""The data plane without Qt: the hub that link workers fill and views read, and the sources that feed it."""
