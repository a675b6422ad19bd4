"""The distributed runtime: Zenoh sessions, credentials and the ACL (``session``), every process shell (router, world, agent, operator, recorder, view), the fleet plan and the launcher."""
