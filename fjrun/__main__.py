from fjrun.cli import command

command()
