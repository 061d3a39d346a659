name: hotel
