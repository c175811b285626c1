from fjrun.cli import main

main()
