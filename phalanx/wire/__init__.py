"""The wire: message definitions, key expressions, validating decoders and the transport protocol (no Zenoh: its sessions and the ACL are in :mod:`phalanx.runtime.session`)."""
