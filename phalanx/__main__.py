from phalanx.runtime.supervisor import adopt_parent_death

adopt_parent_death()  # a child of `phalanx up` dies with it (before anything else starts)

from phalanx.cli import main  # noqa: E402

main()
