name: eth
