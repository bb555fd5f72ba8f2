# Console only: every run writes its own run.log (mpq_cli.runner), also outside Hydra.
version: 1
formatters:
  simple:
    format: "[%(asctime)s][%(levelname)s] %(message)s"
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stderr
root:
  level: INFO
  handlers: [console]
disable_existing_loggers: false
