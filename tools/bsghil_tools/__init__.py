"""Python side of bsg-hil: an independent E2E reference and DBC helpers built on cantools.

These are what the test peer (fault injection, spoofing) and the cross-checks against the Rust
codec use. Nothing here imports from the Rust side: it is written from the same specification.
"""
