from dsdyn.cli import main

main()
