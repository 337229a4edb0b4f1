"""Trial logs: one MCAP per run (:mod:`deploy.log.trial_log`), success-rate tables
(:mod:`deploy.log.report`) and replays (:mod:`deploy.log.replay`)."""
