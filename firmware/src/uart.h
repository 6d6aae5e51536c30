/* UART0 at BAUD_RATE 8N1 with interrupt-driven ring buffers. */
#ifndef UART_H
#define UART_H
#include <stdint.h>
void uart_init(void);
/* The next received byte into *b; 0 if none.  Bytes that arrive while the buffer is full are
 * lost (counted), which the host sees as a bad frame. */
uint8_t uart_getc(uint8_t *b);
/* Queue bytes for sending; returns 0 (nothing queued) if they do not fit. */
uint8_t uart_write(const uint8_t *data, uint8_t len);
/* A received byte is waiting. */
uint8_t uart_rx_pending(void);
/* Free bytes in the transmit buffer. */
uint8_t uart_tx_free(void);
#endif
