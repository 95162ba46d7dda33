"""The local episode viewer: an index of episode files, frames with their scene drawn on, and a small web server."""
