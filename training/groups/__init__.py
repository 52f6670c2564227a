"""The online trajectory group detector scored and fitted on the raw ETH/UCY scenes (`sgnav groups`)."""
