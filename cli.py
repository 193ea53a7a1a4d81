from shbake.cli import run
run()
