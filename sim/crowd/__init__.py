"""The real crowd in the sim: ETH/UCY replays as capsules, contacts, scenarios, the car-model loop."""
