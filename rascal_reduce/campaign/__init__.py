"""Campaign batch reprocessing (``rascal-reduce batch``, ``docs/campaign.md``)."""
