#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "config.h"
#include "uart.h"

/* Sizes are powers of two so that the index wraps with a mask. */
#define RX_SIZE 128u
#define TX_SIZE 128u

static volatile uint8_t rx_buf[RX_SIZE], tx_buf[TX_SIZE];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;
volatile uint16_t uart_rx_overruns;

void uart_init(void)
{
    UCSR0A = _BV(U2X0);                                   /* first: the rate is taken at the UBRR write */
    UBRR0 = (uint16_t)(F_CPU / (8UL * BAUD_RATE) - 1);   /* U2X: 16 MHz / 8 / 1 Mbaud - 1 = 1 */
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);                   /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART0_RX_vect)
{
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_SIZE - 1));
    if (next == rx_tail) {
        uart_rx_overruns++;
        return;
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

ISR(USART0_UDRE_vect)
{
    uint8_t t = tx_tail;
    if (t == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[t];
    tx_tail = (uint8_t)((t + 1) & (TX_SIZE - 1));
}

uint8_t uart_getc(uint8_t *b)
{
    uint8_t t = rx_tail;
    if (t == rx_head)
        return 0;
    *b = rx_buf[t];
    rx_tail = (uint8_t)((t + 1) & (RX_SIZE - 1));
    return 1;
}

uint8_t uart_rx_pending(void)
{
    return rx_tail != rx_head;
}

uint8_t uart_tx_free(void)
{
    return (uint8_t)((tx_tail - tx_head - 1) & (TX_SIZE - 1));
}

uint8_t uart_write(const uint8_t *data, uint8_t len)
{
    uint8_t free_bytes = uart_tx_free();
    if (len > free_bytes)
        return 0;
    uint8_t h = tx_head;
    for (uint8_t i = 0; i < len; i++) {
        tx_buf[h] = data[i];
        h = (uint8_t)((h + 1) & (TX_SIZE - 1));
    }
    tx_head = h;
    UCSR0B |= _BV(UDRIE0);
    return 1;
}
