"""The package's version, on the ground floor: every layer that records it (the replay's
channel metadata, init's config header, the cluster's version check) imports it from here."""

__version__ = "0.1.0"
