"""python -m services.recorder --connect tcp/127.0.0.1:7447 --out logs"""

from common.service import main
from services.recorder.service import NAME, WRITER_FAILED, Recorder, add_arguments

EXIT_WRITER_FAILED = 1

if __name__ == "__main__":
    main(
        NAME,
        "Records everything under the root (and liveliness) to MCAP",
        Recorder.build,
        add_arguments,
        exit_code=lambda: EXIT_WRITER_FAILED if WRITER_FAILED.is_set() else 0,
    )
